//! Motion compensation for time-multiplexed captures: dense optical flow between two
//! tracking frames, and the relight that samples every basis photograph along that flow, scaled
//! to the photograph's capture time, so that all N photographs show the subject where it is at the
//! output instant.
//!
//! - **Flow.** Pyramidal Lucas–Kanade, inverse compositional: at every pixel, a (2r+1)² window of
//!   the first frame is matched in the second frame shifted by that pixel's own flow, iterated
//!   Gauss–Newton with the first frame's structure tensor (Tikhonov-regularised so that textureless
//!   pixels keep the coarser level's estimate), coarse to fine. Frames are compared as
//!   `sqrt(luma / mean luma)`, which keeps specular highlights from dominating the windows. Flow
//!   may be computed at 1/2 or 1/4 of the photographs' resolution ([`FlowSettings::scale`]) and
//!   upsampled (bilinear) to full resolution.
//! - **Reliability.** A forward–backward check (Sundaram et al. 2010): where the backward flow,
//!   taken at the forward flow's end point, does not undo the forward flow
//!   (`|f + b|² > 0.01 (|f|² + |b|²) + 0.5² px²`), the pixel is *unreliable* (occluded or
//!   disoccluded) and every photograph is used unwarped there.
//! - **Warp.** Flow `F` maps the first tracking frame (time `t_a`) onto the second (`t_b`):
//!   a surface point at `x` at `t_a` is at `x + F(x)` at `t_b`. With constant velocity
//!   `u = F / (t_b − t_a)`, the point that is at `x` at the output instant `t_s` was at
//!   `x + u(x) (t_c − t_s)` when photograph `c` was taken, so the aligned photograph is
//!   `P_c(x + F(x) τ_c)` with `τ_c = (t_c − t_s) / (t_b − t_a)` (bilinear). A sample that would
//!   fall outside the image uses the unwarped pixel (*border*). Both fallbacks are counted.

#[cfg(target_arch = "x86_64")]
mod avx2;
pub mod grid;
pub mod warp;

pub use grid::FlowGrid;
use half::f16;
use half::slice::HalfFloatSliceExt;
use rayon::prelude::*;

/// How flow is computed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FlowSettings {
    /// Flow resolution divisor: 1 (full), 2 (half) or 4 (quarter).
    pub scale: usize,
    /// Window radius r (window (2r+1)²).
    pub radius: usize,
    /// Gauss–Newton iterations per pyramid level.
    pub iterations: usize,
    /// Most pyramid levels (fewer when the image gets small).
    pub max_levels: usize,
    /// Run the forward–backward check (doubles the flow's cost).
    pub check: bool,
    /// The estimator.
    pub method: FlowMethod,
    /// Horn–Schunck smoothness: α² as a multiple of the level's mean squared gradient.
    pub smoothness: f32,
}

/// Which flow estimator.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, serde::Serialize)]
pub enum FlowMethod {
    /// Coarse-to-fine Horn–Schunck with warping: a data term linearised about the current flow
    /// plus a quadratic smoothness term, solved by Jacobi sweeps. Fills textureless skin from its
    /// surroundings (a light-stage subject's shading barely changes as it turns).
    #[default]
    HornSchunck,
    /// Pyramidal inverse-compositional Lucas–Kanade (local windows only).
    LucasKanade,
}

impl Default for FlowSettings {
    fn default() -> Self {
        Self {
            scale: 2,
            radius: 3,
            iterations: 6,
            max_levels: 5,
            check: false,
            method: FlowMethod::HornSchunck,
            smoothness: 3.0,
        }
    }
}

/// The bilinear stencil of `(x, y)`, within `[0, w − 1] × [0, h − 1]`, on a `w × h` row-major
/// grid: the indices of the top-left tap, its right, lower and lower-right neighbours (clamped
/// at the last row and column), and the fractions.
#[inline]
#[must_use]
pub(crate) fn stencil(x: f32, y: f32, w: usize, h: usize) -> ([usize; 4], f32, f32) {
    let x0 = (x as usize).min(w.saturating_sub(2));
    let y0 = (y as usize).min(h.saturating_sub(2));
    let (fx, fy) = (x - x0 as f32, y - y0 as f32);
    let x1 = (x0 + 1).min(w - 1);
    let y1 = (y0 + 1).min(h - 1);
    ([y0 * w + x0, y0 * w + x1, y1 * w + x0, y1 * w + x1], fx, fy)
}

/// The bilinear blend of a stencil's four taps `[top-left, top-right, bottom-left,
/// bottom-right]`.
#[inline]
#[must_use]
pub(crate) fn blend([a, b, c, d]: [f32; 4], fx: f32, fy: f32) -> f32 {
    let top = a + fx * (b - a);
    let bot = c + fx * (d - c);
    top + fy * (bot - top)
}

/// A single-channel f32 image.
#[derive(Clone, Debug, PartialEq)]
pub struct Gray {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// Row-major samples.
    pub data: Vec<f32>,
}

impl Gray {
    /// A black image.
    #[must_use]
    pub fn new(width: usize, height: usize) -> Self {
        Self {
            width,
            height,
            data: vec![0.0; width * height],
        }
    }

    #[inline]
    fn at(&self, x: usize, y: usize) -> f32 {
        self.data[y * self.width + x]
    }

    /// Bilinear sample with clamp-to-edge.
    #[inline(always)]
    #[must_use]
    pub fn sample(&self, x: f32, y: f32) -> f32 {
        let (w, h) = (self.width, self.height);
        let x = x.clamp(0.0, (w - 1) as f32);
        let y = y.clamp(0.0, (h - 1) as f32);
        let (t, fx, fy) = stencil(x, y, w, h);
        blend(t.map(|i| self.data[i]), fx, fy)
    }

    /// Half size: the 5-tap binomial low-pass `[1 4 6 4 1] / 16` in each direction (the
    /// Burt–Adelson Gaussian pyramid's REDUCE, edges replicated), then every second sample.
    ///
    /// A 2×2 box average passes much of the band above the new Nyquist frequency: a texture of
    /// period 2–4 px at the coarse level survives as an alias, the coarsest Horn–Schunck level
    /// matches the alias (a flow off by a whole alias period), and the coarse-to-fine upsampling
    /// multiplies that error by 16 (measured: a 4–12 px stretch at 1080p, quarter-resolution flow,
    /// came out with a mean error of 13 px and vertical flow up to 209 px; with 4 levels, 0.04 px).
    #[must_use]
    pub fn half(&self) -> Self {
        const K: [f32; 5] = [1.0 / 16.0, 4.0 / 16.0, 6.0 / 16.0, 4.0 / 16.0, 1.0 / 16.0];
        let (w, h) = (self.width, self.height);
        let (w2, h2) = (w.div_ceil(2), h.div_ceil(2));
        let clamp = |i: isize, n: usize| i.clamp(0, n as isize - 1) as usize;
        // Horizontal pass at the kept columns, then vertical at the kept rows.
        let mut tmp = vec![0.0f32; w2 * h];
        for y in 0..h {
            let row = &self.data[y * w..(y + 1) * w];
            for x in 0..w2 {
                let c = 2 * x as isize;
                tmp[y * w2 + x] = (0..5)
                    .map(|k| K[k] * row[clamp(c + k as isize - 2, w)])
                    .sum();
            }
        }
        let mut out = Self::new(w2, h2);
        for y in 0..h2 {
            let c = 2 * y as isize;
            let rows: [usize; 5] = std::array::from_fn(|k| clamp(c + k as isize - 2, h));
            for x in 0..w2 {
                out.data[y * w2 + x] = (0..5).map(|k| K[k] * tmp[rows[k] * w2 + x]).sum();
            }
        }
        out
    }
}

/// The comparison image of a planar f16 RGB frame: `sqrt(luma / mean luma)`, box-averaged by
/// `scale` in each direction.
///
/// # Panics
/// If `data` is not `3 × width × height` long or `scale` is 0.
#[must_use]
pub(crate) fn comparison_image(data: &[f16], width: usize, height: usize, scale: usize) -> Gray {
    assert!(scale > 0 && data.len() == 3 * width * height);
    let plane = width * height;
    let (w2, h2) = (width.div_ceil(scale), height.div_ceil(scale));
    let mut g = Gray::new(w2, h2);
    // Parallel over output rows; each sums its input rows in order (as a serial pass would).
    // Each input row's luma is computed in one vectorisable pass, then summed per box column
    // in the same order as before (the same bits, a third of the time at 1080p).
    g.data.par_chunks_mut(w2.max(1)).enumerate().for_each_init(
        || vec![0.0f32; 4 * width],
        |r, (y2, out)| {
            let mut count = vec![0u32; out.len()];
            for y in y2 * scale..((y2 + 1) * scale).min(height) {
                let gb = &data[y * width..];
                for ch in 0..3 {
                    gb[ch * plane..ch * plane + width]
                        .convert_to_f32_slice(&mut r[ch * width..(ch + 1) * width]);
                }
                let (rr, rest) = r.split_at_mut(width);
                let (rg, rest) = rest.split_at_mut(width);
                let (rb, lum) = rest.split_at_mut(width);
                luma_row(rr, rg, rb, lum);
                for (j, c) in lum.chunks(scale).enumerate() {
                    let mut sum = 0.0f32;
                    for &l in c {
                        sum += l;
                    }
                    out[j] += sum;
                    count[j] += c.len() as u32;
                }
            }
            for (v, c) in out.iter_mut().zip(&count) {
                *v /= *c as f32;
            }
        },
    );
    let mean = g.data.iter().map(|&v| f64::from(v)).sum::<f64>() / g.data.len().max(1) as f64;
    let inv = if mean > 0.0 { (1.0 / mean) as f32 } else { 0.0 };
    for v in &mut g.data {
        *v = (*v * inv).sqrt();
    }
    g
}

/// `lum = max(0.2126 r + 0.7152 g + 0.0722 b, 0)`, 0 where that is not finite: the portable
/// loop compiled for AVX2 where the CPU has it (`avx2::luma_row`: the same operations,
/// unfused, so the same bits), else as it is.
fn luma_row(r: &[f32], g: &[f32], b: &[f32], lum: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if crate::relight::kernel::simd_available() {
        // SAFETY: the CPU has AVX2 (`simd_available`, just above, checks AVX2, FMA and F16C):
        // all that `avx2::luma_row` needs.
        return unsafe { avx2::luma_row(r, g, b, lum) };
    }
    luma_row_portable(r, g, b, lum);
}

/// [`luma_row`]'s portable loop (also the body of its AVX2 version).
#[inline(always)]
fn luma_row_portable(r: &[f32], g: &[f32], b: &[f32], lum: &mut [f32]) {
    for (((o, &r), &g), &b) in lum.iter_mut().zip(r).zip(g).zip(b) {
        let l = 0.2126 * r + 0.7152 * g + 0.0722 * b;
        *o = if l.is_finite() { l.max(0.0) } else { 0.0 };
    }
}

/// A dense flow field at full resolution, in full-resolution pixels.
#[derive(Clone, Debug, PartialEq)]
pub struct Flow {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// Horizontal displacement per pixel.
    pub u: Vec<f32>,
    /// Vertical displacement per pixel (down is +).
    pub v: Vec<f32>,
    /// Whether the forward–backward check passed (always true without the check).
    pub reliable: Vec<bool>,
}

impl Flow {
    /// Zero flow, every pixel reliable.
    #[must_use]
    pub fn zero(width: usize, height: usize) -> Self {
        Self {
            width,
            height,
            u: vec![0.0; width * height],
            v: vec![0.0; width * height],
            reliable: vec![true; width * height],
        }
    }

    /// Pixels the forward–backward check rejected.
    #[must_use]
    pub fn unreliable(&self) -> usize {
        self.reliable.iter().filter(|r| !**r).count()
    }

    /// The flow field moved to the instant `t_a + sigma (t_b − t_a)` (the flow is measured at
    /// the first tracking frame's positions): at output pixel `x`, the displacement of the point
    /// that is at `x` then, `u'(x) = u(x − sigma u'(x))`, by three fixed-point steps (bilinear).
    /// Without this, a step one and a half periods after the first tracking frame would take the
    /// silhouette's flow from where the silhouette was, several pixels away.
    #[must_use]
    pub fn at_instant(&self, sigma: f32) -> Self {
        if sigma == 0.0 {
            return self.clone();
        }
        let (w, h) = (self.width, self.height);
        let gu = Gray {
            width: w,
            height: h,
            data: self.u.clone(),
        };
        let gv = Gray {
            width: w,
            height: h,
            data: self.v.clone(),
        };
        let mut out = self.clone();
        out.u
            .par_chunks_mut(w)
            .zip(out.v.par_chunks_mut(w))
            .zip(out.reliable.par_chunks_mut(w))
            .enumerate()
            .for_each(|(y, ((ru, rv), rr))| {
                for x in 0..w {
                    let (mut u, mut v) = (ru[x], rv[x]);
                    for _ in 0..3 {
                        let (sx, sy) = (x as f32 - sigma * u, y as f32 - sigma * v);
                        u = gu.sample(sx, sy);
                        v = gv.sample(sx, sy);
                    }
                    let (sx, sy) = (x as f32 - sigma * u, y as f32 - sigma * v);
                    let (qx, qy) = (
                        (sx.round().max(0.0) as usize).min(w - 1),
                        (sy.round().max(0.0) as usize).min(h - 1),
                    );
                    ru[x] = u;
                    rv[x] = v;
                    rr[x] = self.reliable[qy * w + qx];
                }
            });
        out
    }
}

/// Flow on one grid (the flow resolution), in that grid's pixels.
struct Field {
    w: usize,
    h: usize,
    u: Vec<f32>,
    v: Vec<f32>,
}

impl Field {
    fn zero(w: usize, h: usize) -> Self {
        Self {
            w,
            h,
            u: vec![0.0; w * h],
            v: vec![0.0; w * h],
        }
    }

    /// Bilinear resample onto a `w × h` grid whose pixels are `k` times smaller (values × k).
    fn upsample(&self, w: usize, h: usize, k: f32) -> Self {
        let gu = Gray {
            width: self.w,
            height: self.h,
            data: self.u.clone(),
        };
        let gv = Gray {
            width: self.w,
            height: self.h,
            data: self.v.clone(),
        };
        let mut out = Self::zero(w, h);
        let sx = self.w as f32 / w as f32;
        let sy = self.h as f32 / h as f32;
        out.u
            .par_chunks_mut(w)
            .zip(out.v.par_chunks_mut(w))
            .enumerate()
            .for_each(|(y, (ru, rv))| {
                let gy = (y as f32 + 0.5) * sy - 0.5;
                for x in 0..w {
                    let gx = (x as f32 + 0.5) * sx - 0.5;
                    ru[x] = k * gu.sample(gx, gy);
                    rv[x] = k * gv.sample(gx, gy);
                }
            });
        out
    }
}

/// Central-difference gradients (one-sided at the border).
fn gradients(a: &Gray) -> (Vec<f32>, Vec<f32>) {
    let (w, h) = (a.width, a.height);
    let mut gx = vec![0.0; w * h];
    let mut gy = vec![0.0; w * h];
    gx.par_chunks_mut(w.max(1))
        .zip(gy.par_chunks_mut(w.max(1)))
        .enumerate()
        .for_each(|(y, (rx, ry))| {
            for x in 0..w {
                let (xl, xr) = (x.saturating_sub(1), (x + 1).min(w - 1));
                let (yu, yd) = (y.saturating_sub(1), (y + 1).min(h - 1));
                let dx = (xr - xl).max(1) as f32;
                let dy = (yd - yu).max(1) as f32;
                rx[x] = (a.at(xr, y) - a.at(xl, y)) / dx;
                ry[x] = (a.at(x, yd) - a.at(x, yu)) / dy;
            }
        });
    (gx, gy)
}

/// One pyramid level of inverse-compositional Lucas–Kanade, refining `f` in place.
fn refine_level(a: &Gray, b: &Gray, f: &mut Field, s: &FlowSettings) {
    let (w, h) = (a.width, a.height);
    let r = s.radius as isize;
    let (gx, gy) = gradients(a);
    // Tikhonov term: a small fraction of the image's mean window gradient energy, so that a
    // window with no texture keeps its coarser estimate instead of dividing by ~0.
    let mean_e = gx
        .iter()
        .zip(&gy)
        .map(|(x, y)| f64::from(x * x + y * y))
        .sum::<f64>()
        / (w * h).max(1) as f64;
    let lambda = (0.02 * mean_e * ((2 * r + 1) * (2 * r + 1)) as f64) as f32 + 1e-12;
    f.u.par_chunks_mut(w)
        .zip(f.v.par_chunks_mut(w))
        .enumerate()
        .for_each(|(y, (ru, rv))| {
            let mut win: Vec<(usize, usize)> =
                Vec::with_capacity(((2 * r + 1) * (2 * r + 1)) as usize);
            for x in 0..w {
                win.clear();
                let (mut hxx, mut hxy, mut hyy) = (lambda, 0.0f32, lambda);
                for dy in -r..=r {
                    let qy = y as isize + dy;
                    if qy < 0 || qy >= h as isize {
                        continue;
                    }
                    for dx in -r..=r {
                        let qx = x as isize + dx;
                        if qx < 0 || qx >= w as isize {
                            continue;
                        }
                        let q = (qx as usize, qy as usize);
                        let i = q.1 * w + q.0;
                        hxx += gx[i] * gx[i];
                        hxy += gx[i] * gy[i];
                        hyy += gy[i] * gy[i];
                        win.push(q);
                    }
                }
                let det = hxx * hyy - hxy * hxy;
                if !(det > 0.0) {
                    continue;
                }
                let (mut u, mut v) = (ru[x], rv[x]);
                for _ in 0..s.iterations {
                    let (mut bx, mut by) = (0.0f32, 0.0f32);
                    for &(qx, qy) in &win {
                        let i = qy * w + qx;
                        let e = b.sample(qx as f32 + u, qy as f32 + v) - a.data[i];
                        bx += gx[i] * e;
                        by += gy[i] * e;
                    }
                    // Tikhonov pulls the increment toward 0 (keep the current estimate).
                    let du = -(hyy * bx - hxy * by) / det;
                    let dv = -(hxx * by - hxy * bx) / det;
                    u += du;
                    v += dv;
                    if du * du + dv * dv < 1e-4 {
                        break;
                    }
                }
                if u.is_finite() && v.is_finite() {
                    ru[x] = u;
                    rv[x] = v;
                }
            }
        });
}

/// Warps per pyramid level and Jacobi sweeps per warp of Horn–Schunck.
const HS_WARPS: usize = 3;
const HS_SWEEPS: usize = 40;

/// Row `y` of a `w`-wide image.
#[inline]
fn row_of(p: &[f32], w: usize, y: usize) -> &[f32] {
    &p[y * w..(y + 1) * w]
}

/// One row of a Jacobi sweep of Horn–Schunck: the row's image gradients and the precomputed
/// terms of the linearised data term.
struct Sweep<'a> {
    gx: &'a [f32],
    gy: &'a [f32],
    e: &'a [f32],
    ka: &'a [f32],
    kb: &'a [f32],
}

impl Sweep<'_> {
    /// The new `u`, `v` of one row from the rows above, at and below (`[up, mid, down]`, the
    /// border replicated); the interior is written as straight slices so that it vectorises.
    #[inline]
    fn row(&self, u: [&[f32]; 3], v: [&[f32]; 3], ru: &mut [f32], rv: &mut [f32]) {
        let w = ru.len();
        let at = |x: usize, xl: usize, xr: usize, ru: &mut [f32], rv: &mut [f32]| {
            let ub = 0.25 * (u[1][xl] + u[1][xr] + u[0][x] + u[2][x]);
            let vb = 0.25 * (v[1][xl] + v[1][xr] + v[0][x] + v[2][x]);
            let r = self.gx[x] * ub + self.gy[x] * vb + self.e[x];
            ru[x] = ub - self.ka[x] * r;
            rv[x] = vb - self.kb[x] * r;
        };
        if w < 3 {
            for x in 0..w {
                at(x, x.saturating_sub(1), (x + 1).min(w - 1), ru, rv);
            }
            return;
        }
        at(0, 0, 1, ru, rv);
        at(w - 1, w - 2, w - 1, ru, rv);
        let m = w - 2;
        let (ul, ur, uu, ud) = (&u[1][..m], &u[1][2..], &u[0][1..w - 1], &u[2][1..w - 1]);
        let (vl, vr, vu, vd) = (&v[1][..m], &v[1][2..], &v[0][1..w - 1], &v[2][1..w - 1]);
        let (gx, gy, e) = (&self.gx[1..w - 1], &self.gy[1..w - 1], &self.e[1..w - 1]);
        let (ka, kb) = (&self.ka[1..w - 1], &self.kb[1..w - 1]);
        let (ou, ov) = (&mut ru[1..w - 1], &mut rv[1..w - 1]);
        for i in 0..m {
            let ub = 0.25 * (ul[i] + ur[i] + uu[i] + ud[i]);
            let vb = 0.25 * (vl[i] + vr[i] + vu[i] + vd[i]);
            let r = gx[i] * ub + gy[i] * vb + e[i];
            ou[i] = ub - ka[i] * r;
            ov[i] = vb - kb[i] * r;
        }
    }
}

/// One pyramid level of Horn–Schunck with warping, refining `f` in place.
fn horn_schunck_level(a: &Gray, b: &Gray, f: &mut Field, s: &FlowSettings) {
    let (w, h) = (a.width, a.height);
    let n = w * h;
    for _ in 0..HS_WARPS.max(1) {
        // Warp b by the current flow; gradients of the mean of a and the warped b.
        let mut bw = Gray::new(w, h);
        bw.data
            .par_chunks_mut(w.max(1))
            .enumerate()
            .for_each(|(y, row)| {
                for (x, o) in row.iter_mut().enumerate() {
                    let i = y * w + x;
                    *o = b.sample(x as f32 + f.u[i], y as f32 + f.v[i]);
                }
            });
        let mean = Gray {
            width: w,
            height: h,
            data: a
                .data
                .iter()
                .zip(&bw.data)
                .map(|(p, q)| 0.5 * (p + q))
                .collect(),
        };
        let (gx, gy) = gradients(&mean);
        let it: Vec<f32> = bw.data.iter().zip(&a.data).map(|(q, p)| q - p).collect();
        let mean_e = gx
            .iter()
            .zip(&gy)
            .map(|(x, y)| f64::from(x * x + y * y))
            .sum::<f64>()
            / n.max(1) as f64;
        let alpha2 = (f64::from(s.smoothness) * mean_e) as f32 + 1e-12;
        // r = ix ub + iy vb + e with e = it − ix u0 − iy v0; u ← ub − (ix/d) r, v ← vb − (iy/d) r.
        let mut e = vec![0.0f32; n];
        let mut ka = vec![0.0f32; n];
        let mut kb = vec![0.0f32; n];
        e.par_chunks_mut(w.max(1))
            .zip(ka.par_chunks_mut(w.max(1)))
            .zip(kb.par_chunks_mut(w.max(1)))
            .enumerate()
            .for_each(|(y, ((re, ra), rb))| {
                for x in 0..re.len() {
                    let i = y * w + x;
                    let (ix, iy) = (gx[i], gy[i]);
                    let d = alpha2 + ix * ix + iy * iy;
                    re[x] = it[i] - ix * f.u[i] - iy * f.v[i];
                    ra[x] = ix / d;
                    rb[x] = iy / d;
                }
            });
        let (gx, gy) = (&gx, &gy);
        let (e, ka, kb) = (&e, &ka, &kb);
        let mut u = f.u.clone();
        let mut v = f.v.clone();
        let mut nu = vec![0.0f32; n];
        let mut nv = vec![0.0f32; n];
        for _ in 0..HS_SWEEPS {
            let (u_, v_) = (&u, &v);
            nu.par_chunks_mut(w)
                .zip(nv.par_chunks_mut(w))
                .enumerate()
                // At least ~16 K points per task: a coarse level's sweep is a few µs of work,
                // which rayon's fork and wake-ups (40 sweeps × 3 warps per level) exceeded.
                .with_min_len((1 << 14) / w.max(1) + 1)
                .for_each(|(y, (ru, rv))| {
                    let yu = y.saturating_sub(1);
                    let yd = (y + 1).min(h - 1);
                    let o = y * w;
                    let k = Sweep {
                        gx: &gx[o..o + w],
                        gy: &gy[o..o + w],
                        e: &e[o..o + w],
                        ka: &ka[o..o + w],
                        kb: &kb[o..o + w],
                    };
                    k.row(
                        [row_of(u_, w, yu), row_of(u_, w, y), row_of(u_, w, yd)],
                        [row_of(v_, w, yu), row_of(v_, w, y), row_of(v_, w, yd)],
                        ru,
                        rv,
                    );
                });
            std::mem::swap(&mut u, &mut nu);
            std::mem::swap(&mut v, &mut nv);
        }
        f.u = u;
        f.v = v;
    }
}

/// Mean squared gradient per pixel (central differences, as [`gradients`]).
fn gradient_energy(g: &Gray) -> f64 {
    let (gx, gy) = gradients(g);
    gx.iter()
        .zip(&gy)
        .map(|(x, y)| f64::from(x * x + y * y))
        .sum::<f64>()
        / gx.len().max(1) as f64
}

/// Pyramidal flow from `a` to `b` on their own grid.
fn pyramid_flow(a: &Gray, b: &Gray, s: &FlowSettings) -> Field {
    let min_side = match s.method {
        FlowMethod::HornSchunck => 8,
        FlowMethod::LucasKanade => 4 * (s.radius + 1),
    };
    let mut pa = vec![a.clone()];
    let mut pb = vec![b.clone()];
    let mut energy = gradient_energy(a);
    while pa.len() < s.max_levels.max(1) {
        let last = pa.last().expect("non-empty");
        if last.width / 2 < min_side || last.height / 2 < min_side {
            break;
        }
        let na = last.half();
        // Stop where the next level's gradient energy per pixel falls below a quarter of this
        // one's. For a sinusoid of f cycles per pixel here, the reduce (gain cos⁴ πf) and the
        // central differences (gain sin 2πf here, sin 4πf there) give the ratio
        // R(f) = 4 cos²(2πf) cos⁸(πf), falling from 4 at f = 0 to 0 at f = ¼ (the next level's
        // Nyquist limit); R = ¼ at f ≈ 0.17, where the next level would see a period under 3 px.
        // It could tell displacements apart only up to half a period (1.5 px), which the finer
        // levels resolve anyway, while matching the wrong period there puts the flow off by a
        // whole period that every finer level doubles.
        let next = gradient_energy(&na);
        if next < 0.25 * energy {
            break;
        }
        energy = next;
        let nb = pb.last().expect("non-empty").half();
        pa.push(na);
        pb.push(nb);
    }
    let top = pa.len() - 1;
    let mut f = Field::zero(pa[top].width, pa[top].height);
    for l in (0..=top).rev() {
        if l < top {
            f = f.upsample(pa[l].width, pa[l].height, 2.0);
        }
        match s.method {
            FlowMethod::HornSchunck => horn_schunck_level(&pa[l], &pb[l], &mut f, s),
            FlowMethod::LucasKanade => refine_level(&pa[l], &pb[l], &mut f, s),
        }
    }
    f
}

/// Dense flow from tracking frame `a` to tracking frame `b` (planar f16 RGB, `width × height`),
/// upsampled to full resolution, with the forward–backward reliability mask.
///
/// # Panics
/// If either frame is not `3 × width × height` long, or `settings.scale` is 0.
#[must_use]
pub fn estimate(
    a: &[f16],
    b: &[f16],
    width: usize,
    height: usize,
    settings: &FlowSettings,
) -> Flow {
    estimate_grid(a, b, width, height, settings).to_flow()
}

/// [`estimate`] on comparison images already at the flow resolution.
#[must_use]
pub fn estimate_gray(
    ga: &Gray,
    gb: &Gray,
    width: usize,
    height: usize,
    settings: &FlowSettings,
) -> Flow {
    estimate_grid_gray(ga, gb, width, height, settings).to_flow()
}

/// Dense flow from tracking frame `a` to tracking frame `b` as [`estimate`] computes it, kept
/// on the flow grid (not upsampled).
///
/// # Panics
/// If either frame is not `3 × width × height` long, or `settings.scale` is 0.
#[must_use]
pub fn estimate_grid(
    a: &[f16],
    b: &[f16],
    width: usize,
    height: usize,
    settings: &FlowSettings,
) -> FlowGrid {
    let s = settings.scale.max(1);
    let ga = comparison_image(a, width, height, s);
    let gb = comparison_image(b, width, height, s);
    estimate_grid_gray(&ga, &gb, width, height, settings)
}

/// [`estimate_grid`] on comparison images already at the flow resolution.
#[must_use]
pub(crate) fn estimate_grid_gray(
    ga: &Gray,
    gb: &Gray,
    width: usize,
    height: usize,
    settings: &FlowSettings,
) -> FlowGrid {
    let fwd = pyramid_flow(ga, gb, settings);
    let (gw, gh) = (fwd.w, fwd.h);
    let mut ok = vec![true; gw * gh];
    if settings.check {
        let bwd = pyramid_flow(gb, ga, settings);
        let bu = Gray {
            width: gw,
            height: gh,
            data: bwd.u,
        };
        let bv = Gray {
            width: gw,
            height: gh,
            data: bwd.v,
        };
        for y in 0..gh {
            for x in 0..gw {
                let i = y * gw + x;
                let (fu, fv) = (fwd.u[i], fwd.v[i]);
                let (ex, ey) = (x as f32 + fu, y as f32 + fv);
                let (bu_, bv_) = (bu.sample(ex, ey), bv.sample(ex, ey));
                let (su, sv) = (fu + bu_, fv + bv_);
                // In flow-grid pixels: the 0.5 px tolerance is at full resolution.
                let tol = 0.5 / settings.scale.max(1) as f32;
                ok[i] = su * su + sv * sv
                    <= 0.01 * (fu * fu + fv * fv + bu_ * bu_ + bv_ * bv_) + tol * tol;
            }
        }
    }
    // Grid pixels to full-resolution pixels.
    let k = settings.scale.max(1) as f32;
    let to_full = |d: Vec<f32>| Gray {
        width: gw,
        height: gh,
        data: d.into_iter().map(|x| k * x).collect(),
    };
    FlowGrid::from_planes(width, height, to_full(fwd.u), to_full(fwd.v), ok)
}

/// What the compensated relight did with its samples.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct WarpCounts {
    /// Output pixels.
    pub pixels: u64,
    /// Output pixels where the flow was unreliable (every photograph used unwarped).
    pub unreliable: u64,
    /// Photograph samples that fell outside the image (used unwarped).
    pub border: u64,
    /// Photograph samples taken along the flow.
    pub warped: u64,
}

impl std::ops::AddAssign for WarpCounts {
    fn add_assign(&mut self, o: Self) {
        self.pixels += o.pixels;
        self.unreliable += o.unreliable;
        self.border += o.border;
        self.warped += o.warped;
    }
}

/// Errors of the compensated relight.
#[derive(Clone, Debug, thiserror::Error, PartialEq, Eq)]
#[non_exhaustive]
pub enum WarpError {
    /// Photographs, coefficients and time offsets differ in number.
    #[error(
        "compensated relight: {photos} photographs, {coefs} coefficients, {taus} time offsets"
    )]
    CountMismatch {
        /// Photographs.
        photos: usize,
        /// Coefficient triples.
        coefs: usize,
        /// Time offsets.
        taus: usize,
    },
    /// A buffer has the wrong size.
    #[error("compensated relight: buffer {index} has {got} samples, expected {expected}")]
    SizeMismatch {
        /// Photograph index (`usize::MAX`: the output, `usize::MAX - 1`: the flow).
        index: usize,
        /// Samples given.
        got: usize,
        /// Samples expected.
        expected: usize,
    },
    /// The plain relight of the aligned photographs failed.
    #[error("compensated relight: {0}")]
    Relight(String),
}

/// f16 → f32 by table (65 536 entries, built once): the warp's inner loop converts four taps per
/// sample, and a table beats per-value conversion without a target feature.
fn f16_table() -> &'static [f32] {
    static T: std::sync::OnceLock<Vec<f32>> = std::sync::OnceLock::new();
    T.get_or_init(|| (0..=u16::MAX).map(|b| f16::from_bits(b).to_f32()).collect())
}

/// Pixels of a row segment shifted as a whole when its displacement is uniform.
const SEGMENT: usize = 16;
/// Most a pixel's displacement may differ from its segment's (at the largest time offset), in
/// pixels, for the segment to be shifted as a whole: 1/20 px, below what bilinear sampling of an
/// f16 photograph resolves at the gradients of the built-in subjects.
const SEGMENT_TOLERANCE: f32 = 0.05;

/// One compensated relight's inputs, shared by the row tasks.
struct WarpJob<'a> {
    inputs: &'a [&'a [f16]],
    coefs: &'a [[f32; 3]],
    taus: &'a [f32],
    flow: &'a Flow,
    lut: &'a [f32],
    tau_max: f32,
}

impl WarpJob<'_> {
    /// Accumulates the `len` pixels of row `y` from `x0` into `acc` (three planes of one row).
    /// Where the segment's flow is reliable and uniform (within [`SEGMENT_TOLERANCE`] at the
    /// largest time offset), each photograph is shifted as a whole: one bilinear stencil over
    /// contiguous samples; otherwise, and for a shift that would leave the image, pixel by pixel.
    fn segment(&self, y: usize, x0: usize, len: usize, acc: &mut [f32], n: &mut WarpCounts) {
        let f = self.flow;
        let (w, h) = (f.width, f.height);
        let plane = w * h;
        let row = y * w;
        let (mut umin, mut umax, mut vmin, mut vmax) = (f32::MAX, f32::MIN, f32::MAX, f32::MIN);
        let mut all_reliable = true;
        for x in x0..x0 + len {
            let i = row + x;
            n.pixels += 1;
            if !f.reliable[i] {
                n.unreliable += 1;
                all_reliable = false;
            }
            umin = umin.min(f.u[i]);
            umax = umax.max(f.u[i]);
            vmin = vmin.min(f.v[i]);
            vmax = vmax.max(f.v[i]);
        }
        let spread = (umax - umin).max(vmax - vmin) * 0.5 * self.tau_max;
        let uniform = all_reliable && spread <= SEGMENT_TOLERANCE;
        let (us, vs) = (0.5 * (umin + umax), 0.5 * (vmin + vmax));
        let lut = self.lut;
        let mut b0 = [0.0f32; SEGMENT + 1];
        let mut b1 = [0.0f32; SEGMENT + 1];
        for (c, img) in self.inputs.iter().enumerate() {
            let k = self.coefs[c];
            let t = self.taus[c];
            if !uniform {
                for x in x0..x0 + len {
                    self.pixel(img, k, t, x, y, acc, n);
                }
                continue;
            }
            let (dx, dy) = (us * t, vs * t);
            if dx == 0.0 && dy == 0.0 {
                for ch in 0..3 {
                    let src = &img[ch * plane + row + x0..ch * plane + row + x0 + len];
                    let dst = &mut acc[ch * w + x0..ch * w + x0 + len];
                    for (d, s) in dst.iter_mut().zip(src) {
                        *d += k[ch] * lut[s.to_bits() as usize];
                    }
                }
                continue;
            }
            let (sx, sy) = (x0 as f32 + dx, y as f32 + dy);
            let (fx0, fy0) = (sx.floor(), sy.floor());
            if fx0 < 0.0 || fy0 < 0.0 || fx0 as usize + len >= w || fy0 as usize + 1 >= h {
                for x in x0..x0 + len {
                    self.pixel(img, k, t, x, y, acc, n);
                }
                continue;
            }
            n.warped += len as u64;
            let (ix, iy) = (fx0 as usize, fy0 as usize);
            let (fx, fy) = (sx - fx0, sy - fy0);
            for ch in 0..3 {
                let r0 = &img[ch * plane + iy * w + ix..][..=len];
                let r1 = &img[ch * plane + (iy + 1) * w + ix..][..=len];
                for i in 0..=len {
                    b0[i] = lut[r0[i].to_bits() as usize];
                    b1[i] = lut[r1[i].to_bits() as usize];
                }
                let kc = k[ch];
                let dst = &mut acc[ch * w + x0..ch * w + x0 + len];
                for (i, d) in dst.iter_mut().enumerate() {
                    let top = b0[i] + fx * (b0[i + 1] - b0[i]);
                    let bot = b1[i] + fx * (b1[i + 1] - b1[i]);
                    *d += kc * (top + fy * (bot - top));
                }
            }
        }
    }

    /// Accumulates photograph `img` (coefficients `k`, time offset `t`) at pixel `(x, y)`.
    #[allow(clippy::too_many_arguments)]
    fn pixel(
        &self,
        img: &[f16],
        k: [f32; 3],
        t: f32,
        x: usize,
        y: usize,
        acc: &mut [f32],
        n: &mut WarpCounts,
    ) {
        let f = self.flow;
        let (w, h) = (f.width, f.height);
        let plane = w * h;
        let lut = self.lut;
        let i = y * w + x;
        let (fu, fv) = (f.u[i], f.v[i]);
        let sx = x as f32 + fu * t;
        let sy = y as f32 + fv * t;
        let direct = !f.reliable[i] || (fu * t == 0.0 && fv * t == 0.0);
        let outside =
            !(0.0..=(w - 1) as f32).contains(&sx) || !(0.0..=(h - 1) as f32).contains(&sy);
        if direct || outside {
            if outside && !direct {
                n.border += 1;
            }
            for ch in 0..3 {
                acc[ch * w + x] += k[ch] * lut[img[ch * plane + i].to_bits() as usize];
            }
            return;
        }
        n.warped += 1;
        let (t, fx, fy) = stencil(sx, sy, w, h);
        for ch in 0..3 {
            let o = ch * plane;
            let taps = t.map(|i| lut[img[o + i].to_bits() as usize]);
            acc[ch * w + x] += k[ch] * blend(taps, fx, fy);
        }
    }
}

/// `Ok` when buffer `index` (`usize::MAX`: the output) is `len` samples long, a planar RGB image
/// of `plane` samples a channel; else the size error the warps and the compensated relight report.
pub(crate) fn check_planar(index: usize, len: usize, plane: usize) -> Result<(), WarpError> {
    if len == 3 * plane {
        Ok(())
    } else {
        Err(WarpError::SizeMismatch {
            index,
            got: len,
            expected: 3 * plane,
        })
    }
}

/// Relights planar f16 photographs (`3 × width × height` each) with per-photo RGB coefficients,
/// sampling photograph `c` at `x + flow(x) · taus[c]` (see the module comment), into a planar
/// f32 output. With zero flow or all `taus` 0 this is exactly the unwarped weighted sum.
///
/// # Errors
/// Mismatched counts or buffer sizes.
pub fn relight_compensated(
    inputs: &[&[f16]],
    coefs: &[[f32; 3]],
    taus: &[f32],
    flow: &Flow,
    out: &mut [f32],
) -> Result<WarpCounts, WarpError> {
    let (w, h) = (flow.width, flow.height);
    let plane = w * h;
    if coefs.len() != inputs.len() || taus.len() != inputs.len() {
        return Err(WarpError::CountMismatch {
            photos: inputs.len(),
            coefs: coefs.len(),
            taus: taus.len(),
        });
    }
    for (index, x) in inputs.iter().enumerate() {
        check_planar(index, x.len(), plane)?;
    }
    check_planar(usize::MAX, out.len(), plane)?;
    let job = WarpJob {
        inputs,
        coefs,
        taus,
        flow,
        lut: f16_table(),
        tau_max: taus.iter().fold(0.0f32, |m, t| m.max(t.abs())),
    };
    // Rows in parallel; each row writes its three output planes' rows.
    let rows: Vec<(usize, WarpCounts, Vec<f32>)> = (0..h)
        .into_par_iter()
        .map(|y| {
            let mut acc = vec![0.0f32; 3 * w];
            let mut n = WarpCounts::default();
            for x0 in (0..w).step_by(SEGMENT) {
                job.segment(y, x0, SEGMENT.min(w - x0), &mut acc, &mut n);
            }
            (y, n, acc)
        })
        .collect();
    let mut total = WarpCounts::default();
    for (y, n, acc) in rows {
        total += n;
        for ch in 0..3 {
            out[ch * plane + y * w..ch * plane + (y + 1) * w]
                .copy_from_slice(&acc[ch * w..(ch + 1) * w]);
        }
    }
    Ok(total)
}

/// Time offsets `τ_c = (t_c − t_s) / (t_b − t_a)` of photographs taken at `times`, for output
/// instant `t_s` and flow between tracking frames at `t_a < t_b`. `None` if `t_b − t_a` is not a
/// positive finite span.
#[must_use]
pub fn time_offsets(times: &[f64], t_s: f64, t_a: f64, t_b: f64) -> Option<Vec<f32>> {
    let span = t_b - t_a;
    (span.is_finite() && span > 0.0)
        .then(|| times.iter().map(|t| ((t - t_s) / span) as f32).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pattern(w: usize, h: usize, dx: f32, dy: f32) -> Gray {
        let mut g = Gray::new(w, h);
        for y in 0..h {
            for x in 0..w {
                let (fx, fy) = (x as f32 - dx, y as f32 - dy);
                g.data[y * w + x] = 1.0
                    + 0.5 * (fx * 0.21).sin() * (fy * 0.17).cos()
                    + 0.3 * ((fx + fy) * 0.07).sin();
            }
        }
        g
    }

    /// The comparison image equals the plain per-pixel definition bit for bit (a box mean of
    /// the clamped finite luma, in row order, then `sqrt(v / mean)`), with NaN, infinite and
    /// negative samples, boxes cut by the border, and widths that leave an AVX remainder.
    #[test]
    fn the_comparison_image_is_the_box_mean_of_clamped_luma() {
        for (w, h, scale) in [
            (37usize, 11usize, 4usize),
            (64, 16, 8),
            (21, 9, 1),
            (19, 7, 2),
        ] {
            let plane = w * h;
            let data: Vec<f16> = (0..3 * plane)
                .map(|i| match i % 97 {
                    5 => f16::NAN,
                    17 => f16::INFINITY,
                    29 => f16::from_f32(-3.0),
                    _ => f16::from_f32(0.1 + ((i * 37) % 101) as f32 / 50.0),
                })
                .collect();
            let got = comparison_image(&data, w, h, scale);
            let (w2, h2) = (w.div_ceil(scale), h.div_ceil(scale));
            let mut want = vec![0.0f32; w2 * h2];
            for y2 in 0..h2 {
                for x2 in 0..w2 {
                    let (mut acc, mut n) = (0.0f32, 0u32);
                    for y in y2 * scale..((y2 + 1) * scale).min(h) {
                        let mut sum = 0.0f32;
                        for x in x2 * scale..((x2 + 1) * scale).min(w) {
                            let c = |ch: usize| data[ch * plane + y * w + x].to_f32();
                            let l = 0.2126 * c(0) + 0.7152 * c(1) + 0.0722 * c(2);
                            sum += if l.is_finite() { l.max(0.0) } else { 0.0 };
                            n += 1;
                        }
                        acc += sum;
                    }
                    want[y2 * w2 + x2] = acc / n as f32;
                }
            }
            let mean = want.iter().map(|&v| f64::from(v)).sum::<f64>() / want.len() as f64;
            let inv = (1.0 / mean) as f32;
            for (i, (g, v)) in got.data.iter().zip(&want).enumerate() {
                let v = (v * inv).sqrt();
                assert_eq!(
                    g.to_bits(),
                    v.to_bits(),
                    "{w}x{h}/{scale} point {i}: {g} vs {v}"
                );
            }
        }
    }

    #[test]
    fn a_smooth_translation_is_recovered_to_a_tenth_of_a_pixel() {
        // Budget: 0.1 px mean end-point error on a band-limited pattern (the warp error of a
        // 0.1 px misalignment is below the f16 photographs' own rounding at these gradients).
        let (w, h) = (96, 80);
        let a = pattern(w, h, 0.0, 0.0);
        let b = pattern(w, h, 3.3, -1.7);
        let s = FlowSettings {
            scale: 1,
            ..FlowSettings::default()
        };
        let f = estimate_gray(&a, &b, w, h, &s);
        let mut err = 0.0;
        let mut n = 0;
        for y in 8..h - 8 {
            for x in 8..w - 8 {
                let i = y * w + x;
                err += f64::from((f.u[i] - 3.3).hypot(f.v[i] + 1.7));
                n += 1;
            }
        }
        let epe = err / f64::from(n);
        assert!(epe < 0.1, "mean end-point error {epe} px");
    }

    /// Regression (seen in the 1080p motion bench): a texture of period ~31 px on a 480×270 grid
    /// (1080p at quarter-resolution flow), stretched by 1–3 px. Its period is 2 px at the
    /// coarsest level of the default pyramid: with a 2×2 box reduce the alias survived, the
    /// coarsest level matched it, and the upsampled error was 13 px on average (up to 209 px
    /// vertically). Budget: the same 0.1 px mean end-point error as the translation test, and
    /// no vertical flow above 1 px where the true one is zero.
    #[test]
    fn texture_near_the_coarse_levels_nyquist_does_not_corrupt_the_flow() {
        let (w, h) = (480usize, 270usize);
        let img = |shift: f32| {
            let mut g = Gray::new(w, h);
            for y in 0..h {
                for x in 0..w {
                    let fx = x as f32 - shift * (0.5 + x as f32 / w as f32);
                    g.data[y * w + x] =
                        (1.0 + 0.5 * (fx * 0.2).sin() * (y as f32 * 0.16).cos()).sqrt();
                }
            }
            g
        };
        let (a, b) = (img(0.0), img(2.0));
        let s = FlowSettings {
            scale: 1,
            ..FlowSettings::default()
        };
        let f = estimate_gray(&a, &b, w, h, &s);
        let (mut err, mut n, mut vmax) = (0.0f64, 0usize, 0.0f32);
        for y in 4..h - 4 {
            for x in 8..w - 8 {
                let i = y * w + x;
                let want = 2.0 * (0.5 + x as f32 / w as f32);
                err += f64::from((f.u[i] - want).hypot(f.v[i]));
                vmax = vmax.max(f.v[i].abs());
                n += 1;
            }
        }
        let epe = err / n as f64;
        assert!(epe < 0.1, "mean end-point error {epe} px");
        assert!(vmax < 1.0, "largest vertical flow {vmax} px (true: 0)");
    }

    #[test]
    fn identical_frames_give_exactly_zero_flow() {
        let a = pattern(40, 30, 0.0, 0.0);
        let f = estimate_gray(&a, &a, 40, 30, &FlowSettings::default());
        assert!(f.u.iter().chain(&f.v).all(|&v| v == 0.0));
        assert_eq!(f.unreliable(), 0);
    }

    #[test]
    fn zero_offsets_reproduce_the_plain_weighted_sum_exactly() {
        let (w, h) = (7, 5);
        let plane = w * h;
        let p: Vec<Vec<f16>> = (0..3)
            .map(|c| {
                (0..3 * plane)
                    .map(|i| f16::from_f32((i * (c + 1)) as f32 * 0.01))
                    .collect()
            })
            .collect();
        let refs: Vec<&[f16]> = p.iter().map(Vec::as_slice).collect();
        let coefs = [[1.0, 2.0, 3.0], [0.5, -1.0, 0.25], [2.0, 0.0, 1.0]];
        let mut flow = Flow::zero(w, h);
        flow.u.iter_mut().for_each(|u| *u = 1.3);
        let mut out = vec![0.0; 3 * plane];
        let n = relight_compensated(&refs, &coefs, &[0.0; 3], &flow, &mut out).unwrap();
        assert_eq!(n.warped, 0);
        for ch in 0..3 {
            for i in 0..plane {
                let want: f32 = (0..3)
                    .map(|c| coefs[c][ch] * p[c][ch * plane + i].to_f32())
                    .sum();
                assert_eq!(out[ch * plane + i], want);
            }
        }
    }
}
