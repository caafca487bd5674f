//! Real spherical harmonics of any order: evaluation by a stable recurrence, projection of an EM
//! (solid-angle weighted, f64 accumulation), reconstruction, exact rotation of coefficients
//! (Ivanic–Ruedenberg band recurrence) and the `[0,1]`-scaled patterns a light stage can display.
//!
//! Conventions. Real SH are orthonormal on the sphere and indexed `l*(l+1)+m`. Their polar axis is
//! the world's up axis **+Y**. Internally they are evaluated in an "SH frame" obtained from world
//! coordinates by the cyclic (proper) permutation `(xs, ys, zs) = (z, x, y)`, so that the usual
//! formulas apply: `Y_{1,-1} ∝ ys = x`, `Y_{1,0} ∝ zs = y`, `Y_{1,1} ∝ xs = z`. No Condon–Shortley
//! phase is used, so `Y_{l,m}` for `m > 0` is `sqrt(2) K_l^m P_l^m(cosθ) cos(mφ)` with positive `P_l^m`.

use crate::envmap::EnvMap;
use glam::{DMat3, DVec3};
use std::f64::consts::PI;

/// Number of coefficients of an SH expansion up to band `order` inclusive: `(order+1)^2`.
#[inline]
#[must_use]
pub const fn num_coeffs(order: usize) -> usize {
    (order + 1) * (order + 1)
}

/// The largest full order whose coefficient count fits in `budget` (`None` for a zero budget).
#[must_use]
pub fn largest_order_within(budget: usize) -> Option<usize> {
    if budget == 0 {
        return None;
    }
    let mut l = 0;
    while num_coeffs(l + 1) <= budget {
        l += 1;
    }
    Some(l)
}

/// Index of `(l, m)`.
#[inline]
#[must_use]
pub const fn index(l: usize, m: i64) -> usize {
    l * (l + 1) + m as usize
}

/// Normalisation constants `K_l^m` (times sqrt 2 for m != 0) for `0 <= m <= l <= order`.
fn norm_table(order: usize) -> Vec<f64> {
    let mut t = vec![0.0; num_coeffs(order)];
    for l in 0..=order {
        for m in 0..=l {
            // (l-m)!/(l+m)! as a product, stable for high l.
            let mut ratio = 1.0f64;
            for k in (l - m + 1)..=(l + m) {
                ratio /= k as f64;
            }
            let mut k = ((2 * l + 1) as f64 / (4.0 * PI) * ratio).sqrt();
            if m > 0 {
                k *= std::f64::consts::SQRT_2;
            }
            t[l * (l + 1) + m] = k;
        }
    }
    t
}

/// Evaluates SH basis functions up to `order` at directions; caches its normalisation table.
#[derive(Clone, Debug)]
pub struct ShEval {
    order: usize,
    norm: Vec<f64>,
}

impl ShEval {
    #[must_use]
    pub fn new(order: usize) -> Self {
        Self {
            order,
            norm: norm_table(order),
        }
    }

    #[must_use]
    pub fn order(&self) -> usize {
        self.order
    }

    #[must_use]
    pub fn len(&self) -> usize {
        num_coeffs(self.order)
    }

    #[must_use]
    pub fn is_empty(&self) -> bool {
        false
    }

    /// Writes `Y_k(d)` for every `k < (order+1)^2` into `out`. `d` need not be unit length (it is
    /// normalised; a zero vector is treated as +Y).
    ///
    /// # Panics
    /// If `out` is shorter than `(order+1)^2`.
    pub fn eval(&self, d: DVec3, out: &mut [f64]) {
        let d = d.normalize_or(DVec3::Y);
        // SH frame.
        let (xs, ys, zs) = (d.z, d.x, d.y);
        let n = self.order;
        assert!(out.len() >= num_coeffs(n));
        // cos(m phi) sin^m(theta) and sin(m phi) sin^m(theta) as Re/Im of (xs + i ys)^m.
        let mut cm = 1.0f64;
        let mut sm = 0.0f64;
        // pmm = (2m-1)!! (P_m^m / sin^m without the CS phase).
        let mut pmm = 1.0f64;
        for m in 0..=n {
            if m > 0 {
                pmm *= (2 * m - 1) as f64;
                let c = cm * xs - sm * ys;
                let s = cm * ys + sm * xs;
                cm = c;
                sm = s;
            }
            // l = m
            let mut p_lm2 = 0.0;
            let mut p_lm1 = pmm;
            for l in m..=n {
                let p = if l == m {
                    pmm
                } else if l == m + 1 {
                    zs * (2 * m + 1) as f64 * pmm
                } else {
                    ((2 * l - 1) as f64 * zs * p_lm1 - (l + m - 1) as f64 * p_lm2) / (l - m) as f64
                };
                if l > m {
                    p_lm2 = p_lm1;
                    p_lm1 = p;
                }
                let k = self.norm[l * (l + 1) + m];
                if m == 0 {
                    out[l * (l + 1)] = k * p;
                } else {
                    out[l * (l + 1) + m] = k * p * cm;
                    out[l * (l + 1) - m] = k * p * sm;
                }
            }
        }
    }
}

/// `Y_k(d)` for all `k` up to `order`, allocated. Prefer [`ShEval`] in loops.
#[must_use]
pub fn eval_basis_vec(order: usize, d: DVec3) -> Vec<f64> {
    let e = ShEval::new(order);
    let mut v = vec![0.0; num_coeffs(order)];
    e.eval(d, &mut v);
    v
}

/// `Y_k(d)` for all `k` up to `order` into `out`.
pub fn eval_basis(order: usize, d: DVec3, out: &mut [f64]) {
    ShEval::new(order).eval(d, out);
}

/// SH basis values at every pixel of a lat-long grid, pre-multiplied by the pixel solid angle, so a
/// projection is one pass of multiply-adds. Build once per (resolution, order) and reuse.
#[derive(Clone, Debug)]
pub struct ShGrid {
    pub width: usize,
    pub height: usize,
    pub order: usize,
    /// `basis[p * nc + k] = Y_k(d_p)`.
    pub basis: Vec<f64>,
    /// Solid angle of each pixel.
    pub omega: Vec<f64>,
}

impl ShGrid {
    #[must_use]
    pub fn new(width: usize, height: usize, order: usize) -> Self {
        let nc = num_coeffs(order);
        let e = ShEval::new(order);
        let mut basis = vec![0.0; width * height * nc];
        let mut omega = Vec::with_capacity(width * height);
        for r in 0..height {
            let sa = crate::envmap::pixel_solid_angle(width, height, r);
            for c in 0..width {
                let p = r * width + c;
                e.eval(
                    crate::envmap::pixel_dir(width, height, r, c),
                    &mut basis[p * nc..(p + 1) * nc],
                );
                omega.push(sa);
            }
        }
        Self {
            width,
            height,
            order,
            basis,
            omega,
        }
    }

    #[must_use]
    pub fn nc(&self) -> usize {
        num_coeffs(self.order)
    }

    /// Projects RGB pixels (same resolution) onto the basis: `c_k = Σ_p L_p Y_k(d_p) Ω_p`.
    ///
    /// # Panics
    /// If the map's size differs from the grid's.
    #[must_use]
    pub fn project(&self, map: &EnvMap) -> Vec<[f64; 3]> {
        assert_eq!(
            (map.width(), map.height()),
            (self.width, self.height),
            "ShGrid size mismatch"
        );
        let nc = self.nc();
        let mut c = vec![[0.0f64; 3]; nc];
        for (p, px) in map.pixels().iter().enumerate() {
            let w = self.omega[p];
            let l = [px[0] as f64 * w, px[1] as f64 * w, px[2] as f64 * w];
            let b = &self.basis[p * nc..(p + 1) * nc];
            for k in 0..nc {
                c[k][0] += l[0] * b[k];
                c[k][1] += l[1] * b[k];
                c[k][2] += l[2] * b[k];
            }
        }
        c
    }

    /// Projects a scalar field (one value per pixel).
    #[must_use]
    pub fn project_scalar(&self, f: &[f64]) -> Vec<f64> {
        let nc = self.nc();
        let mut c = vec![0.0f64; nc];
        for (p, &v) in f.iter().enumerate() {
            let w = v * self.omega[p];
            let b = &self.basis[p * nc..(p + 1) * nc];
            for k in 0..nc {
                c[k] += w * b[k];
            }
        }
        c
    }

    /// Reconstructs RGB at every pixel from the first `num_coeffs(order)` coefficients
    /// (`order <= self.order`).
    #[must_use]
    pub(crate) fn reconstruct(&self, coeffs: &[[f64; 3]], order: usize) -> Vec<[f64; 3]> {
        let nc = self.nc();
        let used = num_coeffs(order.min(self.order)).min(coeffs.len());
        let np = self.width * self.height;
        let mut out = vec![[0.0f64; 3]; np];
        for (p, o) in out.iter_mut().enumerate() {
            let b = &self.basis[p * nc..p * nc + used];
            for k in 0..used {
                o[0] += coeffs[k][0] * b[k];
                o[1] += coeffs[k][1] * b[k];
                o[2] += coeffs[k][2] * b[k];
            }
        }
        out
    }
}

/// Projects an EM onto SH up to `order` (builds a one-off [`ShGrid`]).
#[must_use]
pub fn project(map: &EnvMap, order: usize) -> Vec<[f64; 3]> {
    ShGrid::new(map.width(), map.height(), order).project(map)
}

/// Evaluates an RGB SH expansion in direction `d`.
#[must_use]
pub fn eval_rgb(coeffs: &[[f64; 3]], order: usize, d: DVec3) -> [f64; 3] {
    let y = eval_basis_vec(order, d);
    let mut o = [0.0; 3];
    for (k, yk) in y.iter().enumerate().take(coeffs.len()) {
        for ch in 0..3 {
            o[ch] += coeffs[k][ch] * yk;
        }
    }
    o
}

/// World → SH-frame permutation matrix: `v_sh = P * v_world`.
fn world_to_sh() -> DMat3 {
    // rows: xs = z, ys = x, zs = y
    DMat3::from_cols(
        DVec3::new(0.0, 1.0, 0.0),
        DVec3::new(0.0, 0.0, 1.0),
        DVec3::new(1.0, 0.0, 0.0),
    )
}

/// Band-wise rotation matrices for SH coefficients (Ivanic & Ruedenberg 1996, with the 1998
/// corrections). For a world rotation `R`, [`ShRotation::apply`] turns the coefficients of `f` into
/// those of `f'(d) = f(R^-1 d)`: the map rotated by `R`. Exact for every band (no resampling).
#[derive(Clone, Debug)]
pub struct ShRotation {
    order: usize,
    /// `bands[l]` is a `(2l+1)^2` row-major matrix indexed `[m+l][n+l]`.
    bands: Vec<Vec<f64>>,
}

impl ShRotation {
    /// Rotation matrices up to `order` for the world rotation `rot` (orthonormal; a matrix that is
    /// not is orthonormalised first via its polar factor approximation by Gram–Schmidt).
    #[must_use]
    pub fn new(rot: &DMat3, order: usize) -> Self {
        let r = orthonormalize(rot);
        let p = world_to_sh();
        let rs = p * r * p.transpose();
        // Band 1 in (y, z, x) order of the SH frame: index -1 -> ys(1), 0 -> zs(2), 1 -> xs(0).
        let axis = |i: i64| -> usize {
            match i {
                -1 => 1,
                0 => 2,
                _ => 0,
            }
        };
        let mut bands: Vec<Vec<f64>> = Vec::with_capacity(order + 1);
        bands.push(vec![1.0]);
        if order >= 1 {
            let mut b1 = vec![0.0; 9];
            for m in -1i64..=1 {
                for n in -1i64..=1 {
                    // rs is column-major: rs.col(j)[i] = rs[i][j]
                    b1[((m + 1) * 3 + (n + 1)) as usize] = rs.col(axis(n))[axis(m)];
                }
            }
            bands.push(b1);
        }
        for l in 2..=order {
            let b = ir_band(l, &bands[1], &bands[l - 1]);
            bands.push(b);
        }
        Self { order, bands }
    }

    #[must_use]
    pub fn order(&self) -> usize {
        self.order
    }

    /// The `(2l+1)×(2l+1)` matrix of band `l`, row-major.
    #[must_use]
    pub fn band(&self, l: usize) -> &[f64] {
        &self.bands[l]
    }

    /// Rotates RGB coefficients (up to `min(order, available)` bands; higher bands are copied).
    #[must_use]
    pub fn apply(&self, c: &[[f64; 3]]) -> Vec<[f64; 3]> {
        let mut out = c.to_vec();
        for l in 0..=self.order {
            let off = l * l;
            let n = 2 * l + 1;
            if off + n > c.len() {
                break;
            }
            let b = &self.bands[l];
            for i in 0..n {
                let mut acc = [0.0f64; 3];
                for j in 0..n {
                    let w = b[i * n + j];
                    for ch in 0..3 {
                        acc[ch] += w * c[off + j][ch];
                    }
                }
                out[off + i] = acc;
            }
        }
        out
    }

    /// Rotates scalar coefficients.
    #[must_use]
    pub fn apply_scalar(&self, c: &[f64]) -> Vec<f64> {
        let rgb: Vec<[f64; 3]> = c.iter().map(|&v| [v, 0.0, 0.0]).collect();
        self.apply(&rgb).into_iter().map(|v| v[0]).collect()
    }
}

/// Gram–Schmidt orthonormalisation of a 3×3 matrix's columns (keeps proper orientation).
#[must_use]
pub(crate) fn orthonormalize(m: &DMat3) -> DMat3 {
    let x = m.x_axis.normalize_or(DVec3::X);
    let mut y = m.y_axis - x * x.dot(m.y_axis);
    y = y.normalize_or(x.any_orthonormal_vector());
    let z = x.cross(y);
    DMat3::from_cols(x, y, z)
}

fn ir_band(l: usize, r1: &[f64], prev: &[f64]) -> Vec<f64> {
    let li = l as i64;
    let n = 2 * l + 1;
    let pn = 2 * l - 1;
    let r1g = |i: i64, j: i64| r1[((i + 1) * 3 + (j + 1)) as usize];
    let pg = |a: i64, b: i64| prev[((a + li - 1) * pn as i64 + (b + li - 1)) as usize];
    let p = |i: i64, a: i64, b: i64| -> f64 {
        if b == li {
            r1g(i, 1) * pg(a, li - 1) - r1g(i, -1) * pg(a, -li + 1)
        } else if b == -li {
            r1g(i, 1) * pg(a, -li + 1) + r1g(i, -1) * pg(a, li - 1)
        } else {
            r1g(i, 0) * pg(a, b)
        }
    };
    let mut out = vec![0.0; n * n];
    for m in -li..=li {
        for nn in -li..=li {
            let d: f64 = if m == 0 { 1.0 } else { 0.0 };
            let denom = if nn.abs() < li {
                ((li + nn) * (li - nn)) as f64
            } else {
                ((2 * li) * (2 * li - 1)) as f64
            };
            let am = m.abs();
            let u = (((li + m) * (li - m)) as f64 / denom).sqrt();
            let v = 0.5
                * ((1.0 + d) * ((li + am - 1) * (li + am)) as f64 / denom).sqrt()
                * (1.0 - 2.0 * d);
            let w = -0.5 * (((li - am - 1) * (li - am)) as f64 / denom).max(0.0).sqrt() * (1.0 - d);
            let mut val = 0.0;
            if u != 0.0 {
                val += u * p(0, m, nn);
            }
            if v != 0.0 {
                let vv = if m == 0 {
                    p(1, 1, nn) + p(-1, -1, nn)
                } else if m > 0 {
                    let d1: f64 = if m == 1 { 1.0 } else { 0.0 };
                    p(1, m - 1, nn) * (1.0 + d1).sqrt() - p(-1, -m + 1, nn) * (1.0 - d1)
                } else {
                    let d1: f64 = if m == -1 { 1.0 } else { 0.0 };
                    p(1, m + 1, nn) * (1.0 - d1) + p(-1, -m - 1, nn) * (1.0 + d1).sqrt()
                };
                val += v * vv;
            }
            if w != 0.0 {
                let ww = if m > 0 {
                    p(1, m + 1, nn) + p(-1, -m - 1, nn)
                } else {
                    p(1, m - 1, nn) - p(-1, -m + 1, nn)
                };
                val += w * ww;
            }
            out[((m + li) * n as i64 + (nn + li)) as usize] = val;
        }
    }
    out
}

/// How an SH basis function was shown on a light stage: the stage displays
/// `pattern = (Y_k - offset) / scale`, in `[0, 1]`, so a photograph under the true function is
/// `scale * photo(pattern) + offset * photo(uniform)`.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StagePattern {
    pub scale: f64,
    pub offset: f64,
}

impl StagePattern {
    /// The true SH value from the displayed pattern value.
    #[inline]
    #[must_use]
    pub fn unscale(&self, pattern: f64) -> f64 {
        self.scale * pattern + self.offset
    }
}

/// The `[0,1]` pattern of SH basis function `index` (of `order`) at the given light directions, and
/// the scale and offset that undo it. A constant function (`Y_00`) is shown as all-on (pattern 1,
/// offset 0), so its photograph is the uniform-light photograph.
#[must_use]
pub fn stage_pattern(order: usize, index: usize, dirs: &[DVec3]) -> (Vec<f64>, StagePattern) {
    let e = ShEval::new(order);
    let mut buf = vec![0.0; e.len()];
    let vals: Vec<f64> = dirs
        .iter()
        .map(|d| {
            e.eval(*d, &mut buf);
            buf[index]
        })
        .collect();
    let lo = vals.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = vals.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let range = hi - lo;
    if !(range > 1e-12 * hi.abs().max(lo.abs()).max(1e-300)) {
        // Constant over the stage: show it as all-on.
        return (
            vec![1.0; dirs.len()],
            StagePattern {
                scale: hi,
                offset: 0.0,
            },
        );
    }
    let pat = vals
        .iter()
        .map(|v| ((v - lo) / range).clamp(0.0, 1.0))
        .collect();
    (
        pat,
        StagePattern {
            scale: range,
            offset: lo,
        },
    )
}

/// Zonal convolution weights (Funk–Hecke) of the clamped cosine `max(0, cos)`: the factor `A_l`
/// with which band `l` of a radiance expansion becomes irradiance (Ramamoorthi–Hanrahan).
#[must_use]
pub fn clamped_cosine_band(l: usize) -> f64 {
    match l {
        0 => PI,
        1 => 2.0 * PI / 3.0,
        _ if l % 2 == 1 => 0.0,
        _ => {
            // A_l = 2π (-1)^(l/2 - 1) / ((l+2)(l-1)) * l! / (2^l ((l/2)!)^2)
            let mut r = 1.0f64; // l! / (2^l ((l/2)!)^2) computed stably
            let h = l / 2;
            for k in 1..=h {
                r *= (h + k) as f64 / (4.0 * k as f64);
            }
            let sign = if (h - 1).is_multiple_of(2) { 1.0 } else { -1.0 };
            2.0 * PI * sign / (((l + 2) * (l - 1)) as f64) * r
        }
    }
}
