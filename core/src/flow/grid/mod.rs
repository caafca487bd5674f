//! A flow field kept on the grid it was computed on (the flow resolution), in full-resolution
//! pixels, read at any full-resolution position by bilinear interpolation. The reference-instant
//! warp ([`super::warp`]) reads it row by row instead of upsampling it to every pixel, and moves
//! it to a step's instant on the grid (16× fewer points at quarter resolution than at full).
//!
//! Backends: the portable loops here, and the AVX2 + FMA + F16C ones (`avx2`: the row upsample,
//! the row blend, the move to an instant), chosen at run time in `upsample_row`, `blend_rows`
//! and `simd_row`; the tests compare the two.

use super::{blend, stencil, Flow, Gray};
use rayon::prelude::*;
use std::sync::OnceLock;

#[cfg(target_arch = "x86_64")]
mod avx2;

/// A dense flow on a coarse grid over a `width × height` image.
#[derive(Clone, Debug)]
pub struct FlowGrid {
    /// Full-resolution width in pixels.
    pub width: usize,
    /// Full-resolution height in pixels.
    pub height: usize,
    /// Horizontal displacement at each grid point, in full-resolution pixels.
    pub u: Gray,
    /// Vertical displacement at each grid point (down is +), in full-resolution pixels.
    pub v: Gray,
    /// Whether the forward–backward check passed at each grid point (always true without it).
    pub reliable: Vec<bool>,
    /// The column map ([`Self::column_map`]), built on first use by [`Self::row`] (a cache:
    /// not part of equality, and rebuilt there if the sizes changed since).
    cols: OnceLock<(usize, Vec<(u32, f32)>)>,
}

impl PartialEq for FlowGrid {
    fn eq(&self, o: &Self) -> bool {
        (self.width, self.height) == (o.width, o.height)
            && self.u == o.u
            && self.v == o.v
            && self.reliable == o.reliable
    }
}

impl FlowGrid {
    /// Zero flow on a `gw × gh` grid over a `width × height` image.
    #[must_use]
    pub fn zero(width: usize, height: usize, gw: usize, gh: usize) -> Self {
        Self {
            width,
            height,
            u: Gray::new(gw, gh),
            v: Gray::new(gw, gh),
            reliable: vec![true; gw * gh],
            cols: OnceLock::new(),
        }
    }

    /// A field from its grid planes (full-resolution pixels) and reliability mask.
    ///
    /// # Panics
    /// If the planes and the mask differ in size.
    #[must_use]
    pub(crate) fn from_planes(
        width: usize,
        height: usize,
        u: Gray,
        v: Gray,
        reliable: Vec<bool>,
    ) -> Self {
        assert!(
            u.width == v.width && u.height == v.height && reliable.len() == u.data.len(),
            "flow grid planes differ in size"
        );
        Self {
            width,
            height,
            u,
            v,
            reliable,
            cols: OnceLock::new(),
        }
    }

    /// Grid columns per full-resolution pixel (1 at full resolution, about 1/4 at quarter).
    fn sx(&self) -> f32 {
        self.u.width as f32 / self.width as f32
    }

    fn sy(&self) -> f32 {
        self.u.height as f32 / self.height as f32
    }

    /// Grid coordinates of full-resolution position `(x, y)` (pixel centres line up, as in a
    /// bilinear resize).
    #[inline]
    fn grid_pos(&self, x: f32, y: f32) -> (f32, f32) {
        ((x + 0.5) * self.sx() - 0.5, (y + 0.5) * self.sy() - 0.5)
    }

    /// The displacement at full-resolution position `(x, y)` (bilinear, clamped at the edge).
    #[inline]
    #[must_use]
    pub fn sample(&self, x: f32, y: f32) -> (f32, f32) {
        let (gx, gy) = self.grid_pos(x, y);
        (self.u.sample(gx, gy), self.v.sample(gx, gy))
    }

    /// Whether every displacement is exactly zero.
    #[must_use]
    pub fn is_zero(&self) -> bool {
        self.u.data.iter().chain(&self.v.data).all(|&d| d == 0.0)
    }

    /// Whether the forward–backward check passed at every grid point.
    #[must_use]
    pub(crate) fn all_reliable(&self) -> bool {
        self.reliable.iter().all(|&r| r)
    }

    /// Largest displacement magnitude on the grid (either component), full-resolution pixels.
    #[must_use]
    pub fn max_abs(&self) -> f32 {
        self.u
            .data
            .iter()
            .chain(&self.v.data)
            .fold(0.0f32, |m, d| m.max(d.abs()))
    }

    /// The field moved to the instant `t_a + sigma (t_b − t_a)`, on the grid: at the
    /// full-resolution position `X` of each grid point, `u'(X) = u(X − sigma u'(X))` by three
    /// fixed-point steps, as [`Flow::at_instant`] does at every pixel.
    #[must_use]
    pub fn at_instant(&self, sigma: f32) -> Self {
        self.at_instant_with(sigma, true)
    }

    /// [`Self::at_instant`] with the AVX2 rows allowed or not (tests compare the two).
    #[must_use]
    pub(crate) fn at_instant_with(&self, sigma: f32, simd: bool) -> Self {
        if sigma == 0.0 {
            return self.clone();
        }
        let (gw, gh) = (self.u.width, self.u.height);
        let (sx, sy) = (self.sx(), self.sy());
        let (uu, vv) = (&self.u.data, &self.v.data);
        let (gxmax, gymax) = ((gw - 1) as f32, (gh - 1) as f32);
        // Both planes at grid position (gx, gy), bilinear, clamped at the edge.
        let bil = |gx: f32, gy: f32| -> (f32, f32) {
            let (gx, gy) = (gx.clamp(0.0, gxmax), gy.clamp(0.0, gymax));
            let (t, fx, fy) = stencil(gx, gy, gw, gh);
            (
                blend(t.map(|i| uu[i]), fx, fy),
                blend(t.map(|i| vv[i]), fx, fy),
            )
        };
        let mut out = Self::from_planes(
            self.width,
            self.height,
            self.u.clone(),
            self.v.clone(),
            self.reliable.clone(),
        );
        let mut reliable = self.reliable.clone();
        let all_reliable = self.all_reliable();
        out.u
            .data
            .par_chunks_mut(gw)
            .zip(out.v.data.par_chunks_mut(gw))
            .zip(reliable.par_chunks_mut(gw))
            .enumerate()
            .for_each(|(j, ((ru, rv), rr))| {
                // Grid point (i, j) sits at full-resolution X; X − σu is at grid position
                // (i − σ u sx, j − σ v sy).
                let j_f = j as f32;
                let done = simd_row(uu, vv, [gw, gh, j], [sigma, sx, sy], ru, rv, simd);
                for i in done..gw {
                    let i_f = i as f32;
                    let (mut u, mut v) = (ru[i], rv[i]);
                    for _ in 0..3 {
                        (u, v) = bil(i_f - sigma * u * sx, j_f - sigma * v * sy);
                    }
                    ru[i] = u;
                    rv[i] = v;
                }
                if !all_reliable {
                    for i in 0..gw {
                        let (qx, qy) = (i as f32 - sigma * ru[i] * sx, j_f - sigma * rv[i] * sy);
                        let qi = (qx.round().max(0.0) as usize).min(gw - 1);
                        let qj = (qy.round().max(0.0) as usize).min(gh - 1);
                        rr[i] = self.reliable[qj * gw + qi];
                    }
                }
            });
        out.reliable = reliable;
        out
    }

    /// The column map of a full-resolution row: for each pixel `x`, the grid column to its left
    /// and the weight of the one to its right (the same for every row).
    #[must_use]
    fn column_map(&self) -> Vec<(u32, f32)> {
        let gw = self.u.width;
        let sx = self.sx();
        (0..self.width)
            .map(|x| {
                let g = ((x as f32 + 0.5) * sx - 0.5).clamp(0.0, (gw - 1) as f32);
                let i0 = (g as usize).min(gw.saturating_sub(2));
                (i0 as u32, if gw > 1 { g - i0 as f32 } else { 0.0 })
            })
            .collect()
    }

    /// Full-resolution row `y` of the field times `tau`, into `du`, `dv` (`width` each).
    /// Returns whether every grid point this row reads is reliable. One row alone: a warp
    /// reads its rows through [`FieldRows`], which upsamples each grid row once for the
    /// several full-resolution rows between it and the next.
    pub fn row(&self, y: usize, tau: f32, du: &mut [f32], dv: &mut [f32]) -> bool {
        self.row_values(y, tau, du, dv);
        self.row_reliable(y)
    }

    /// The two grid rows that full-resolution row `y` blends, and the blend weight.
    #[inline]
    fn row_pair(&self, y: usize) -> (usize, usize, f32) {
        let gh = self.u.height;
        let g = ((y as f32 + 0.5) * self.sy() - 0.5).clamp(0.0, (gh - 1) as f32);
        let j0 = (g as usize).min(gh.saturating_sub(2));
        let j1 = (j0 + 1).min(gh - 1);
        (j0, j1, if gh > 1 { g - j0 as f32 } else { 0.0 })
    }

    /// Whether every grid point row `y` reads ([`Self::row`]) is reliable. A warp asks once per
    /// field ([`Self::all_reliable`]) and per row only when that fails: this byte loop over two
    /// grid rows had been 8% of a 1080p warp's time, for a check that is off by default.
    #[must_use]
    pub(crate) fn row_reliable(&self, y: usize) -> bool {
        let gw = self.u.width;
        let (j0, j1, _) = self.row_pair(y);
        self.reliable[j0 * gw..][..gw].iter().all(|&r| r)
            && self.reliable[j1 * gw..][..gw].iter().all(|&r| r)
    }

    /// [`Self::row`]'s values without the reliability check (the same values as
    /// [`FieldRows::row`], bit for bit).
    pub(crate) fn row_values(&self, y: usize, tau: f32, du: &mut [f32], dv: &mut [f32]) {
        FieldRows::new(self).row(y, tau, du, dv);
    }

    /// Whether the grid point nearest full-resolution pixel `(x, y)` is reliable.
    #[inline]
    #[must_use]
    pub(crate) fn reliable_at(&self, x: usize, y: usize) -> bool {
        let (gw, gh) = (self.u.width, self.u.height);
        let gx = ((x * gw) / self.width).min(gw - 1);
        let gy = ((y * gh) / self.height).min(gh - 1);
        self.reliable[gy * gw + gx]
    }

    /// The field upsampled to every full-resolution pixel (bilinear), with the reliability of
    /// each pixel's grid cell.
    #[must_use]
    pub fn to_flow(&self) -> Flow {
        let (w, h) = (self.width, self.height);
        let mut f = Flow::zero(w, h);
        let all = self.all_reliable();
        f.u.par_chunks_mut(w)
            .zip(f.v.par_chunks_mut(w))
            .zip(f.reliable.par_chunks_mut(w))
            .enumerate()
            .for_each_init(
                || FieldRows::new(self),
                |rows, (y, ((ru, rv), rr))| {
                    rows.row(y, 1.0, ru, rv);
                    if !all {
                        for (x, r) in rr.iter_mut().enumerate() {
                            *r = self.reliable_at(x, y);
                        }
                    }
                },
            );
        f
    }
}

/// The full-resolution rows of a [`FlowGrid`], read in any order and fastest in row order:
/// the two grid rows a row blends are upsampled to full width (along the column map, the AVX2
/// upsample at integer ratios) and kept while the following rows blend the same pair, so a
/// grid row is upsampled once for the `ratio` rows that read it instead of once per row (at an
/// eighth of 1080p the per-row upsample had been a third of a warp). Row `y` is then
/// `tau · (H₀ + fy (H₁ − H₀))`: `tau` is the last operation, so a row at `tau` is bit for bit
/// `tau` times the row at 1 (a batched warp, [`super::warp::warp_planar_many`], upsamples
/// each row once for all its photographs).
pub(crate) struct FieldRows<'g> {
    grid: &'g FlowGrid,
    cols: std::borrow::Cow<'g, [(u32, f32)]>,
    ratio: usize,
    /// The grid rows held in `up` (`j0`, `j1`).
    pair: Option<(usize, usize)>,
    /// Grid rows `j0` and `j1` of u, then of v, upsampled to full width.
    up: [Vec<f32>; 4],
}

impl<'g> FieldRows<'g> {
    /// The rows of `grid` (nothing upsampled yet).
    #[must_use]
    pub fn new(grid: &'g FlowGrid) -> Self {
        let (gw, w) = (grid.u.width, grid.width);
        let cols = match grid.cols.get_or_init(|| (gw, grid.column_map())) {
            (g, c) if *g == gw && c.len() == w => std::borrow::Cow::Borrowed(c.as_slice()),
            _ => std::borrow::Cow::Owned(grid.column_map()),
        };
        Self {
            grid,
            cols,
            ratio: if gw > 0 && w % gw == 0 { w / gw } else { 0 },
            pair: None,
            up: std::array::from_fn(|_| vec![0.0; w]),
        }
    }

    /// Grid row `j` of both planes upsampled into `up[k]` (u) and `up[k + 2]` (v).
    fn upsample(&mut self, j: usize, k: usize) {
        let g = self.grid;
        let gw = g.u.width;
        for (plane, slot) in [(&g.u.data, k), (&g.v.data, k + 2)] {
            upsample_row(
                &plane[j * gw..][..gw],
                &self.cols,
                self.ratio,
                &mut self.up[slot],
                true,
            );
        }
    }

    /// Full-resolution row `y` times `tau` into `du`, `dv` (at least `width` each).
    pub fn row(&mut self, y: usize, tau: f32, du: &mut [f32], dv: &mut [f32]) {
        let w = self.grid.width;
        let (j0, j1, fy) = self.grid.row_pair(y);
        match self.pair {
            Some(p) if p == (j0, j1) => {}
            // The next pair down: its first row is the held second one.
            Some((_, b)) if b == j0 => {
                self.up.swap(0, 1);
                self.up.swap(2, 3);
                self.upsample(j1, 1);
            }
            _ => {
                self.upsample(j0, 0);
                self.upsample(j1, 1);
            }
        }
        self.pair = Some((j0, j1));
        let [u0, u1, v0, v1] = &self.up;
        for (out, a, b) in [(&mut du[..w], u0, u1), (&mut dv[..w], v0, v1)] {
            blend_rows(out, a, b, fy, tau);
        }
    }
}

/// `out = tau · (a + fy (b − a))`, element-wise: the portable loop compiled for AVX2 where the
/// CPU has it (`avx2::blend_rows`: the same operations, unfused, so the same bits), else as it
/// is.
fn blend_rows(out: &mut [f32], a: &[f32], b: &[f32], fy: f32, tau: f32) {
    #[cfg(target_arch = "x86_64")]
    if crate::relight::kernel::simd_available() {
        // SAFETY: the CPU has AVX2 (`simd_available`, just above, checks AVX2, FMA and F16C):
        // all that `avx2::blend_rows` needs.
        return unsafe { avx2::blend_rows(out, a, b, fy, tau) };
    }
    blend_rows_portable(out, a, b, fy, tau);
}

/// [`blend_rows`]' portable loop (also the body of its AVX2 version).
#[inline(always)]
fn blend_rows_portable(out: &mut [f32], a: &[f32], b: &[f32], fy: f32, tau: f32) {
    for ((o, a), b) in out.iter_mut().zip(a).zip(b) {
        *o = tau * (a + fy * (b - a));
    }
}

/// `out[x] = vb[i0] + fx (vb[i0 + 1] − vb[i0])` along the column map `cols` (`(i0, fx)` per
/// pixel). Where the width is exactly `ratio` = 2, 4 or 8 pixel columns per grid column, the map
/// repeats every 8 pixels, and the AVX2 path (`avx2::upsample`) takes each block's two taps with
/// two permutes of one load of `vb` (no gathers), in the portable path's operations (no FMA), so
/// the two agree bit for bit (tested); `simd` false forces the portable path.
fn upsample_row(vb: &[f32], cols: &[(u32, f32)], ratio: usize, out: &mut [f32], simd: bool) {
    let gw = vb.len();
    let last = gw.saturating_sub(1);
    let tap = |(i0, fx): (u32, f32)| {
        let a = vb[i0 as usize];
        let b = vb[(i0 as usize + 1).min(last)];
        a + fx * (b - a)
    };
    let (start, end) = {
        #[cfg(target_arch = "x86_64")]
        {
            if simd && crate::relight::kernel::simd_available() {
                // SAFETY: AVX2, FMA and F16C were detected just above (`simd_available`): all
                // that `avx2::upsample` needs (it checks its own bounds).
                unsafe { avx2::upsample(vb, ratio, out) }
            } else {
                (0, 0)
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            let _ = (ratio, simd);
            (0, 0)
        }
    };
    for x in (0..start).chain(end..out.len()) {
        out[x] = tap(cols[x]);
    }
}

/// The AVX2 part of one row of [`FlowGrid::at_instant`]: grid points `0..k` of row `j`, `k` a
/// multiple of 8 (0 without AVX2/FMA, on a grid narrower or lower than 2, or `simd` false).
fn simd_row(
    u: &[f32],
    v: &[f32],
    [gw, gh, j]: [usize; 3],
    [sigma, sx, sy]: [f32; 3],
    ru: &mut [f32],
    rv: &mut [f32],
    simd: bool,
) -> usize {
    #[cfg(target_arch = "x86_64")]
    if simd
        && gw >= 2
        && gh >= 2
        && u.len() == gw * gh
        && v.len() == gw * gh
        && ru.len() >= gw
        && rv.len() >= gw
        && u.len() < i32::MAX as usize
        && crate::relight::kernel::simd_available()
    {
        // SAFETY: AVX2, FMA and F16C were detected (`simd_available`), and the grid and row
        // sizes `avx2::row` requires were checked, all in the condition above.
        return unsafe { avx2::row(u, v, [gw, gh, j], [sigma, sx, sy], ru, rv) };
    }
    let _ = (u, v, gw, gh, j, sigma, sx, sy, ru, rv, simd);
    0
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ramp(w: usize, h: usize, gw: usize, gh: usize) -> FlowGrid {
        let mut g = FlowGrid::zero(w, h, gw, gh);
        for j in 0..gh {
            for i in 0..gw {
                g.u.data[j * gw + i] = 0.3 * i as f32 - 0.1 * j as f32;
                g.v.data[j * gw + i] = 0.05 * (i * j) as f32;
            }
        }
        g
    }

    #[test]
    fn rows_match_pointwise_sampling() {
        let g = ramp(37, 23, 10, 6);
        let (mut du, mut dv) = (vec![0.0; 37], vec![0.0; 37]);
        for y in 0..23 {
            g.row(y, 0.7, &mut du, &mut dv);
            for x in 0..37 {
                let (u, v) = g.sample(x as f32, y as f32);
                assert!((du[x] - 0.7 * u).abs() < 1e-5, "{x},{y}");
                assert!((dv[x] - 0.7 * v).abs() < 1e-5, "{x},{y}");
            }
        }
    }

    /// Grids of exactly 2 and 4 pixel columns per grid column take the AVX2 upsample: the rows
    /// equal the portable path's bit for bit and match pointwise sampling; other widths (and
    /// grids too narrow for a block) take the portable path.
    #[test]
    fn integer_ratio_rows_match_the_portable_path_and_pointwise_sampling() {
        for (w, gw) in [
            (1920usize, 480usize),
            (1920, 240),
            (96, 12),
            (64, 8),
            (96, 24),
            (96, 48),
            (40, 10),
            (16, 4),
            (30, 8),
        ] {
            let (h, gh) = (20, 5);
            let mut g = FlowGrid::zero(w, h, gw, gh);
            for (i, (u, v)) in g.u.data.iter_mut().zip(&mut g.v.data).enumerate() {
                *u = 3.0 * ((i as f32) * 0.37).sin() + 1.0;
                *v = -2.0 * ((i as f32) * 0.21).cos();
            }
            let (mut du, mut dv) = (vec![0.0; w], vec![0.0; w]);
            let cols = g.column_map();
            for y in [0, 3, 11, 19] {
                g.row(y, -0.8, &mut du, &mut dv);
                // The two grid rows upsampled by the portable path, then blended vertically.
                let gy = ((y as f32 + 0.5) * g.sy() - 0.5).clamp(0.0, (gh - 1) as f32);
                let j0 = (gy as usize).min(gh - 2);
                let fy = gy - j0 as f32;
                for (plane, got) in [(&g.u.data, &du), (&g.v.data, &dv)] {
                    let up = |j: usize| {
                        let mut r = vec![0.0; w];
                        upsample_row(&plane[j * gw..][..gw], &cols, w / gw, &mut r, false);
                        r
                    };
                    let (h0, h1) = (up(j0), up(j0 + 1));
                    for x in 0..w {
                        let want = -0.8 * (h0[x] + fy * (h1[x] - h0[x]));
                        assert_eq!(got[x].to_bits(), want.to_bits(), "{w}/{gw} row {y} px {x}");
                    }
                }
                for x in 0..w {
                    let (u, v) = g.sample(x as f32, y as f32);
                    assert!((du[x] + 0.8 * u).abs() < 1e-5, "{w}/{gw} {x},{y}");
                    assert!((dv[x] + 0.8 * v).abs() < 1e-5, "{w}/{gw} {x},{y}");
                }
            }
        }
    }

    /// [`FieldRows`] keeps the upsampled grid rows between calls: rows read in order, in
    /// reverse, in a scrambled order and one at a time (a fresh reader each) are the same bits.
    #[test]
    fn field_rows_in_any_order_are_the_same_rows() {
        for (w, h, gw, gh) in [
            (96usize, 40usize, 12usize, 5usize),
            (37, 23, 10, 6),
            (64, 9, 8, 1),
        ] {
            let mut g = FlowGrid::zero(w, h, gw, gh);
            for (i, (u, v)) in g.u.data.iter_mut().zip(&mut g.v.data).enumerate() {
                *u = 2.0 * ((i as f32) * 0.41).sin();
                *v = -1.5 * ((i as f32) * 0.17).cos();
            }
            let alone: Vec<(Vec<f32>, Vec<f32>)> = (0..h)
                .map(|y| {
                    let (mut du, mut dv) = (vec![0.0; w], vec![0.0; w]);
                    g.row_values(y, 0.6, &mut du, &mut dv);
                    (du, dv)
                })
                .collect();
            let scrambled: Vec<usize> = (0..h).map(|k| (k * 7 + 3) % h).collect();
            let orders: [Vec<usize>; 3] = [(0..h).collect(), (0..h).rev().collect(), scrambled];
            for order in orders {
                let mut rows = FieldRows::new(&g);
                let (mut du, mut dv) = (vec![0.0; w], vec![0.0; w]);
                for &y in &order {
                    rows.row(y, 0.6, &mut du, &mut dv);
                    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                    assert_eq!(bits(&du), bits(&alone[y].0), "{w}x{h} row {y}");
                    assert_eq!(bits(&dv), bits(&alone[y].1), "{w}x{h} row {y}");
                }
            }
        }
    }

    #[test]
    fn at_instant_on_a_full_resolution_grid_matches_the_per_pixel_flow() {
        let g = ramp(12, 9, 12, 9);
        let a = g.at_instant(0.6).to_flow();
        let b = g.to_flow().at_instant(0.6);
        for (p, q) in a.u.iter().zip(&b.u).chain(a.v.iter().zip(&b.v)) {
            assert!((p - q).abs() < 1e-5, "{p} vs {q}");
        }
    }

    #[test]
    fn the_simd_rows_of_at_instant_match_the_portable_rows() {
        // FMA rounding only: a few ulps of displacements of a few pixels.
        let mut g = FlowGrid::zero(90, 70, 23, 18);
        for (i, (u, v)) in g.u.data.iter_mut().zip(&mut g.v.data).enumerate() {
            *u = 5.0 * ((i as f32) * 0.37).sin() + 2.0;
            *v = 3.0 * ((i as f32) * 0.11).cos();
        }
        // And smooth fields on a wider grid, whose blocks take the window loads: a stretch with
        // vertical motion near zero (rows flip between neighbours: the three-row window), and a
        // uniform fractional shift (every block straight).
        let (gw, gh) = (64, 20);
        let mut stretch = FlowGrid::zero(4 * gw, 4 * gh, gw, gh);
        let mut uniform = FlowGrid::zero(4 * gw, 4 * gh, gw, gh);
        for (k, ((u, v), (uu, vu))) in stretch
            .u
            .data
            .iter_mut()
            .zip(&mut stretch.v.data)
            .zip(uniform.u.data.iter_mut().zip(&mut uniform.v.data))
            .enumerate()
        {
            let (i, j) = ((k % gw) as f32, (k / gw) as f32);
            (*u, *v) = (4.0 + 0.1 * i, 0.05 * (0.7 * i + j).sin());
            (*uu, *vu) = (2.6, -1.4);
        }
        let cases = [0.4f32, 1.0, -1.3]
            .into_iter()
            .flat_map(|s| [(&g, s), (&stretch, s), (&uniform, s)]);
        for (g, sigma) in cases {
            let (a, b) = (
                g.at_instant_with(sigma, true),
                g.at_instant_with(sigma, false),
            );
            for (p, q) in
                a.u.data
                    .iter()
                    .zip(&b.u.data)
                    .chain(a.v.data.iter().zip(&b.v.data))
            {
                assert!((p - q).abs() <= 1e-4, "sigma {sigma}: {p} vs {q}");
            }
        }
    }

    #[test]
    fn a_uniform_flow_is_the_same_at_any_instant() {
        let mut g = FlowGrid::zero(40, 30, 10, 8);
        g.u.data.iter_mut().for_each(|u| *u = 2.5);
        g.v.data.iter_mut().for_each(|v| *v = -1.0);
        assert_eq!(g.at_instant(1.7), g);
    }
}
