//! A flow field kept on the grid it was computed on (the flow resolution), in full-resolution
//! pixels, read at any full-resolution position by bilinear interpolation. The reference-instant
//! warp ([`super::warp`]) reads it row by row instead of upsampling it to every pixel, and moves
//! it to a step's instant on the grid (16× fewer points at quarter resolution than at full).

use super::{Flow, Gray};
use rayon::prelude::*;
use std::sync::OnceLock;

/// A dense flow on a coarse grid over a `width × height` image.
#[derive(Clone, Debug, PartialEq)]
pub struct FlowGrid {
    /// Full-resolution width in pixels.
    pub width: usize,
    /// Full-resolution height in pixels.
    pub height: usize,
    /// Horizontal displacement at each grid point, in full-resolution pixels. (A change to `u`
    /// or `v` after the first [`Self::row`] is not seen by later rows: build a new field.)
    pub u: Gray,
    /// Vertical displacement at each grid point (down is +), in full-resolution pixels.
    pub v: Gray,
    /// Whether the forward–backward check passed at each grid point (always true without it).
    pub reliable: Vec<bool>,
    /// The grid rows upsampled to full width (`u`, `v`; `gh × width` each), built on first use
    /// by [`Self::row`]: a row is then one vertical blend of two of them.
    hrows: OnceLock<(Vec<f32>, Vec<f32>)>,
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
            hrows: OnceLock::new(),
        }
    }

    /// A field from its grid planes (full-resolution pixels) and reliability mask.
    ///
    /// # Panics
    /// If the planes and the mask differ in size.
    #[must_use]
    pub fn from_planes(width: usize, height: usize, u: Gray, v: Gray, reliable: Vec<bool>) -> Self {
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
            hrows: OnceLock::new(),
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
    pub fn all_reliable(&self) -> bool {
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
            let i0 = (gx as usize).min(gw.saturating_sub(2));
            let j0 = (gy as usize).min(gh.saturating_sub(2));
            let (fx, fy) = (gx - i0 as f32, gy - j0 as f32);
            let i1 = (i0 + 1).min(gw - 1);
            let j1 = (j0 + 1).min(gh - 1);
            let (a, b, c, d) = (j0 * gw + i0, j0 * gw + i1, j1 * gw + i0, j1 * gw + i1);
            let lerp = |p: &[f32]| {
                let top = p[a] + fx * (p[b] - p[a]);
                let bot = p[c] + fx * (p[d] - p[c]);
                top + fy * (bot - top)
            };
            (lerp(uu), lerp(vv))
        };
        let mut out = Self::from_planes(
            self.width,
            self.height,
            self.u.clone(),
            self.v.clone(),
            self.reliable.clone(),
        );
        let mut reliable = self.reliable.clone();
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
                for i in 0..gw {
                    let i_f = i as f32;
                    let (mut u, mut v) = (ru[i], rv[i]);
                    for _ in 0..3 {
                        (u, v) = bil(i_f - sigma * u * sx, j_f - sigma * v * sy);
                    }
                    let (qx, qy) = (i_f - sigma * u * sx, j_f - sigma * v * sy);
                    let qi = (qx.round().max(0.0) as usize).min(gw - 1);
                    let qj = (qy.round().max(0.0) as usize).min(gh - 1);
                    ru[i] = u;
                    rv[i] = v;
                    rr[i] = self.reliable[qj * gw + qi];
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

    /// The grid rows upsampled to full width (bilinear in x), built once.
    fn hrows(&self) -> &(Vec<f32>, Vec<f32>) {
        self.hrows.get_or_init(|| {
            let (gw, gh, w) = (self.u.width, self.u.height, self.width);
            let cols = self.column_map();
            let up = |g: &Gray| {
                let mut out = vec![0.0f32; gh * w];
                for (j, row) in out.chunks_mut(w.max(1)).enumerate() {
                    let src = &g.data[j * gw..][..gw];
                    for (o, &(i0, fx)) in row.iter_mut().zip(&cols) {
                        let i0 = i0 as usize;
                        let i1 = (i0 + 1).min(gw - 1);
                        *o = src[i0] + fx * (src[i1] - src[i0]);
                    }
                }
                out
            };
            (up(&self.u), up(&self.v))
        })
    }

    /// Full-resolution row `y` of the field times `tau`, into `du`, `dv` (`width` each).
    /// Returns whether every grid point this row reads is reliable.
    pub fn row(&self, y: usize, tau: f32, du: &mut [f32], dv: &mut [f32]) -> bool {
        let (gw, gh, w) = (self.u.width, self.u.height, self.width);
        let g = ((y as f32 + 0.5) * self.sy() - 0.5).clamp(0.0, (gh - 1) as f32);
        let j0 = (g as usize).min(gh.saturating_sub(2));
        let j1 = (j0 + 1).min(gh - 1);
        let fy = if gh > 1 { g - j0 as f32 } else { 0.0 };
        let (hu, hv) = self.hrows();
        for (plane, out) in [(hu, du), (hv, dv)] {
            let (r0, r1) = (&plane[j0 * w..][..w], &plane[j1 * w..][..w]);
            for ((o, a), b) in out.iter_mut().zip(r0).zip(r1) {
                *o = tau * (a + fy * (b - a));
            }
        }
        self.reliable[j0 * gw..][..gw].iter().all(|&r| r)
            && self.reliable[j1 * gw..][..gw].iter().all(|&r| r)
    }

    /// Whether the grid point nearest full-resolution pixel `(x, y)` is reliable.
    #[inline]
    #[must_use]
    pub fn reliable_at(&self, x: usize, y: usize) -> bool {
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
            .for_each(|(y, ((ru, rv), rr))| {
                self.row(y, 1.0, ru, rv);
                if !all {
                    for (x, r) in rr.iter_mut().enumerate() {
                        *r = self.reliable_at(x, y);
                    }
                }
            });
        f
    }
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
    fn a_uniform_flow_is_the_same_at_any_instant() {
        let mut g = FlowGrid::zero(40, 30, 10, 8);
        g.u.data.iter_mut().for_each(|u| *u = 2.5);
        g.v.data.iter_mut().for_each(|v| *v = -1.0);
        assert_eq!(g.at_instant(1.7), g);
    }
}
