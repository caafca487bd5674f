//! Lat-long environment maps (EMs): the direction convention, per-pixel solid angles, luminance and
//! area-weighted downsampling to a working resolution.
//!
//! Convention (HDRShop/Debevec lat-long, seen from inside, right-handed, **+Y up**): row 0 is the
//! zenith, pixel centres sit at `theta = pi*(row+0.5)/H`, `phi = 2*pi*(col+0.5)/W`, and the direction of
//! a pixel is `d = (-sin(theta)*sin(phi), cos(theta), sin(theta)*cos(phi))`. The centre column looks
//! toward -Z and the column at 3/4 of the width toward +X. Every pixel carries its solid angle
//! `(2*pi/W)*(pi/H)*sin(theta)`; every integral over the sphere in relume uses it.

pub mod io;

use glam::{DVec3, Vec3};
use std::f64::consts::PI;

/// Rec.709 luminance of a linear RGB triple.
#[inline]
#[must_use]
pub fn luminance(c: [f32; 3]) -> f32 {
    0.2126 * c[0] + 0.7152 * c[1] + 0.0722 * c[2]
}

/// Rec.709 luminance in f64.
#[inline]
#[must_use]
pub(crate) fn luminance64(c: [f64; 3]) -> f64 {
    0.2126 * c[0] + 0.7152 * c[1] + 0.0722 * c[2]
}

/// A lat-long HDR environment map: linear, scene-referred Rec.709 RGB, row-major, row 0 = zenith.
#[derive(Clone, Debug, PartialEq)]
pub struct EnvMap {
    width: usize,
    height: usize,
    data: Vec<[f32; 3]>,
}

/// Direction of the centre of pixel (`row`, `col`) in a `w`×`h` lat-long map (see the module docs).
#[inline]
#[must_use]
pub fn pixel_dir(w: usize, h: usize, row: usize, col: usize) -> DVec3 {
    let theta = PI * (row as f64 + 0.5) / h as f64;
    let phi = 2.0 * PI * (col as f64 + 0.5) / w as f64;
    angles_to_dir(theta, phi)
}

/// Direction for polar angle `theta` (from +Y) and lat-long azimuth `phi`.
#[inline]
#[must_use]
pub fn angles_to_dir(theta: f64, phi: f64) -> DVec3 {
    let (st, ct) = theta.sin_cos();
    let (sp, cp) = phi.sin_cos();
    DVec3::new(-st * sp, ct, st * cp)
}

/// Inverse of [`angles_to_dir`]: `(theta, phi)` with `theta` in `[0, pi]`, `phi` in `[0, 2*pi)`.
/// A zero vector maps to the zenith.
#[inline]
#[must_use]
pub fn dir_to_angles(d: DVec3) -> (f64, f64) {
    let d = d.normalize_or(DVec3::Y);
    let theta = d.y.clamp(-1.0, 1.0).acos();
    let mut phi = (-d.x).atan2(d.z);
    if phi < 0.0 {
        phi += 2.0 * PI;
    }
    if phi >= 2.0 * PI {
        phi -= 2.0 * PI;
    }
    (theta, phi)
}

/// Solid angle of a pixel in row `row` of a `w`×`h` lat-long map (the design's formula).
#[inline]
#[must_use]
pub fn pixel_solid_angle(w: usize, h: usize, row: usize) -> f64 {
    let theta = PI * (row as f64 + 0.5) / h as f64;
    (2.0 * PI / w as f64) * (PI / h as f64) * theta.sin()
}

impl EnvMap {
    /// A map from row-major pixels.
    ///
    /// # Panics
    /// If `data.len() != width * height` or a dimension is zero.
    #[must_use]
    pub fn from_pixels(width: usize, height: usize, data: Vec<[f32; 3]>) -> Self {
        assert!(
            width > 0 && height > 0,
            "EnvMap dimensions must be non-zero"
        );
        assert_eq!(
            data.len(),
            width * height,
            "EnvMap pixel count must be width*height"
        );
        Self {
            width,
            height,
            data,
        }
    }

    /// A black map.
    #[must_use]
    pub fn black(width: usize, height: usize) -> Self {
        Self::from_pixels(width, height, vec![[0.0; 3]; width * height])
    }

    /// A map whose every pixel is `f(direction)`.
    #[must_use]
    pub fn from_fn(width: usize, height: usize, f: impl Fn(DVec3) -> [f32; 3]) -> Self {
        let mut data = Vec::with_capacity(width * height);
        for r in 0..height {
            for c in 0..width {
                data.push(f(pixel_dir(width, height, r, c)));
            }
        }
        Self::from_pixels(width, height, data)
    }

    #[inline]
    #[must_use]
    pub fn width(&self) -> usize {
        self.width
    }
    #[inline]
    #[must_use]
    pub fn height(&self) -> usize {
        self.height
    }
    #[inline]
    #[must_use]
    pub fn pixels(&self) -> &[[f32; 3]] {
        &self.data
    }
    #[inline]
    pub fn pixels_mut(&mut self) -> &mut [[f32; 3]] {
        &mut self.data
    }
    #[inline]
    #[must_use]
    pub fn get(&self, row: usize, col: usize) -> [f32; 3] {
        self.data[row * self.width + col]
    }
    #[inline]
    #[must_use]
    pub fn dir(&self, row: usize, col: usize) -> DVec3 {
        pixel_dir(self.width, self.height, row, col)
    }
    #[inline]
    #[must_use]
    pub fn solid_angle(&self, row: usize) -> f64 {
        pixel_solid_angle(self.width, self.height, row)
    }

    /// Per-pixel solid angles, row-major (the quadrature weights of every sphere integral).
    #[must_use]
    pub fn solid_angles(&self) -> Vec<f64> {
        let mut w = Vec::with_capacity(self.data.len());
        for r in 0..self.height {
            let s = self.solid_angle(r);
            w.extend(std::iter::repeat_n(s, self.width));
        }
        w
    }

    /// Per-pixel luminance, f64.
    #[must_use]
    pub fn luminance(&self) -> Vec<f64> {
        self.data.iter().map(|c| luminance(*c) as f64).collect()
    }

    /// Integral of RGB radiance over the sphere (f64 accumulation): the map's total "power".
    #[must_use]
    pub fn integral(&self) -> [f64; 3] {
        let mut acc = [0.0f64; 3];
        for r in 0..self.height {
            let s = self.solid_angle(r);
            for c in 0..self.width {
                let p = self.data[r * self.width + c];
                for k in 0..3 {
                    acc[k] += p[k] as f64 * s;
                }
            }
        }
        acc
    }

    /// Nearest-pixel lookup in direction `d`.
    #[must_use]
    pub fn lookup_nearest(&self, d: DVec3) -> [f32; 3] {
        let (row, col) = self.pixel_of(d);
        self.get(row, col)
    }

    /// The pixel (`row`, `col`) containing direction `d`.
    #[must_use]
    pub fn pixel_of(&self, d: DVec3) -> (usize, usize) {
        let (theta, phi) = dir_to_angles(d);
        let row = ((theta / PI * self.height as f64) as usize).min(self.height - 1);
        let col = ((phi / (2.0 * PI) * self.width as f64) as usize).min(self.width - 1);
        (row, col)
    }

    /// Bilinear lookup in direction `d` (wraps in azimuth, clamps at the poles).
    #[must_use]
    pub(crate) fn lookup_bilinear(&self, d: DVec3) -> [f32; 3] {
        let (theta, phi) = dir_to_angles(d);
        let y = theta / PI * self.height as f64 - 0.5;
        let x = phi / (2.0 * PI) * self.width as f64 - 0.5;
        let y0 = y.floor();
        let x0 = x.floor();
        let fy = (y - y0) as f32;
        let fx = (x - x0) as f32;
        let h = self.height as i64;
        let w = self.width as i64;
        let r0 = (y0 as i64).clamp(0, h - 1) as usize;
        let r1 = (y0 as i64 + 1).clamp(0, h - 1) as usize;
        let c0 = (x0 as i64).rem_euclid(w) as usize;
        let c1 = (x0 as i64 + 1).rem_euclid(w) as usize;
        let mut out = [0.0f32; 3];
        let p00 = self.get(r0, c0);
        let p01 = self.get(r0, c1);
        let p10 = self.get(r1, c0);
        let p11 = self.get(r1, c1);
        for k in 0..3 {
            let top = p00[k] + (p01[k] - p00[k]) * fx;
            let bot = p10[k] + (p11[k] - p10[k]) * fx;
            out[k] = top + (bot - top) * fy;
        }
        out
    }

    /// Area-weighted (solid-angle-weighted) box downsampling to `w`×`h`. Power is conserved exactly
    /// when `w`, `h` divide the source size; otherwise each source pixel is split between the target
    /// pixels its extent overlaps (separable coverage in row and column), so power is conserved too.
    ///
    /// # Panics
    /// If `w` or `h` is zero.
    #[must_use]
    pub fn downsample(&self, w: usize, h: usize) -> EnvMap {
        assert!(w > 0 && h > 0);
        if w == self.width && h == self.height {
            return self.clone();
        }
        // Column coverage: source column c spans [c, c+1) * (w / W) in target units.
        let col_cov = coverage(self.width, w);
        let row_cov = coverage(self.height, h);
        let mut acc = vec![[0.0f64; 3]; w * h];
        let mut wsum = vec![0.0f64; w * h];
        let mut rowbuf = vec![[0.0f64; 3]; w];
        let mut rowsa = vec![0.0f64; w];
        for r in 0..self.height {
            let sa = self.solid_angle(r);
            rowbuf.iter_mut().for_each(|v| *v = [0.0; 3]);
            rowsa.iter_mut().for_each(|v| *v = 0.0);
            for c in 0..self.width {
                let p = self.data[r * self.width + c];
                for &(tc, f) in &col_cov[c] {
                    for k in 0..3 {
                        rowbuf[tc][k] += p[k] as f64 * f;
                    }
                    rowsa[tc] += f;
                }
            }
            for &(tr, f) in &row_cov[r] {
                let wgt = f * sa;
                for tc in 0..w {
                    let o = tr * w + tc;
                    for k in 0..3 {
                        acc[o][k] += rowbuf[tc][k] * wgt;
                    }
                    wsum[o] += rowsa[tc] * wgt;
                }
            }
        }
        let data = acc
            .iter()
            .zip(&wsum)
            .map(|(a, &s)| {
                if s > 0.0 {
                    [(a[0] / s) as f32, (a[1] / s) as f32, (a[2] / s) as f32]
                } else {
                    [0.0; 3]
                }
            })
            .collect();
        EnvMap::from_pixels(w, h, data)
    }

    /// The map seen through a world rotation: `out(d) = self(R^-1 d)` (bilinear resampling).
    #[must_use]
    pub fn rotated(&self, rot: &glam::DMat3) -> EnvMap {
        let inv = rot.transpose();
        EnvMap::from_fn(self.width, self.height, |d| self.lookup_bilinear(inv * d))
    }

    /// Scale every pixel by `s`.
    pub fn scale(&mut self, s: f32) {
        for p in &mut self.data {
            for v in p.iter_mut() {
                *v *= s;
            }
        }
    }
}

/// For each of `n` source cells, the (target index, fraction of the source cell) pairs it covers when
/// `[0, n)` is mapped onto `[0, m)`.
fn coverage(n: usize, m: usize) -> Vec<Vec<(usize, f64)>> {
    let scale = m as f64 / n as f64;
    (0..n)
        .map(|i| {
            let a = i as f64 * scale;
            let b = (i + 1) as f64 * scale;
            let mut v = Vec::new();
            let mut t = a.floor() as usize;
            while (t as f64) < b && t < m {
                let lo = a.max(t as f64);
                let hi = b.min(t as f64 + 1.0);
                if hi > lo {
                    v.push((t, (hi - lo) / scale));
                }
                t += 1;
            }
            v
        })
        .collect()
}

/// f32 direction helper for kernels.
#[inline]
#[must_use]
pub fn to_vec3(d: DVec3) -> Vec3 {
    d.as_vec3()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn convention_centre_column_looks_minus_z_and_three_quarters_plus_x() {
        let (w, h) = (64, 32);
        // Row nearest the horizon: h/2 - 1 or h/2; check horizontal components.
        let d = pixel_dir(w, h, h / 2, w / 2);
        assert!(d.z < -0.99, "{d:?}");
        let d = pixel_dir(w, h, h / 2, 3 * w / 4);
        assert!(d.x > 0.99, "{d:?}");
        let d = pixel_dir(w, h, 0, 0);
        assert!(d.y > 0.99);
    }

    #[test]
    fn solid_angles_sum_to_4pi() {
        let m = EnvMap::black(37, 19);
        let s: f64 = m.solid_angles().iter().sum();
        // The centre-sample formula over-estimates slightly on a coarse grid (0.12% at 19 rows).
        assert!((s - 4.0 * PI).abs() < 2e-3 * 4.0 * PI, "{s}");
    }

    #[test]
    fn angles_round_trip() {
        for r in 0..16 {
            for c in 0..32 {
                let d = pixel_dir(32, 16, r, c);
                let m = EnvMap::black(32, 16);
                assert_eq!(m.pixel_of(d), (r, c));
            }
        }
    }

    #[test]
    fn downsample_conserves_power_even_for_non_divisible_sizes() {
        let m = EnvMap::from_fn(100, 50, |d| {
            [(d.y.max(0.0) * 3.0) as f32, 1.0, (d.x * d.x) as f32]
        });
        for (w, h, tol) in [(50, 25, 0.02), (32, 16, 0.02), (7, 3, 0.08)] {
            let s = m.downsample(w, h);
            let a = m.integral();
            let b = s.integral();
            for k in 0..3 {
                // The solid angle of a coarse pixel is the design's formula at its centre, not the
                // exact band area, so allow the quadrature difference.
                assert!(
                    (a[k] - b[k]).abs() / a[k].abs().max(1e-9) < tol,
                    "{w}x{h} {a:?} {b:?}"
                );
            }
        }
    }
}
