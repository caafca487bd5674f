//! One bilinear warp of a planar RGB image along a [`FlowGrid`]: `dst(x) = src(x + τ F(x))`.
//! The reference-instant compensation (the application's `process::compensate`) builds on it:
//! relighting is linear, so instead of sampling all N photographs along the flow for every
//! output frame ([`super::relight_compensated`]), each photograph is warped once to a reference
//! instant (the newest tracking frame), the aligned photographs are relit by the plain kernel,
//! and the relit frame is warped once to the step's instant. In sliding demux a photograph
//! serves N steps, so a step costs about three warps instead of N.
//!
//! A sample that would fall outside the image, or a pixel whose grid cell failed the
//! forward–backward check, takes the unwarped pixel; both are counted. With `τ = 0` or a zero
//! field the warp is an exact copy.
//!
//! Backends: the portable row here (`warp_row`), and the AVX2 + FMA + F16C rows (`avx2`),
//! which [`Texel::row_simd`] chooses at run time for a row's whole blocks of 8 pixels; the
//! portable row finishes the row and is the reference the tests compare the AVX2 rows with.

use super::grid::FieldRows;
use super::{blend, check_planar, f16_table, stencil, FlowGrid, WarpCounts, WarpError};
use half::f16;
use rayon::prelude::*;

#[cfg(target_arch = "x86_64")]
mod avx2;

/// The fewest consecutive rows a warp task takes: the field's grid rows are upsampled once per
/// run of rows that read them ([`FieldRows`]), 8 rows per grid row at an eighth.
const ROWS_PER_TASK: usize = 16;

/// A sample type the warp reads and writes.
pub trait Texel: Copy + Send + Sync + 'static {
    /// The value as f32 (`lut`: the f16 table, unused by f32).
    fn get(self, lut: &[f32]) -> f32;
    /// The value from f32 (rounded to nearest).
    fn put(v: f32) -> Self;
    /// This type's AVX2 row (the `avx2` backend), with [`Self::row_simd`]'s contract.
    ///
    /// # Safety
    /// The CPU must support AVX2, FMA and F16C; `r.simd_ok()`, and each `out` row holds at
    /// least `r.w` samples.
    #[cfg(target_arch = "x86_64")]
    unsafe fn avx_row(r: &Row<'_, Self>, out: &mut [&mut [Self]; 3], n: &mut WarpCounts) -> usize;
    /// The SIMD path of one output row ([`Row`]): writes pixels `0..k` and returns `k`, a
    /// multiple of 8 (0 where the CPU has no AVX2/FMA/F16C, where the sizes do not suit it, or
    /// where `simd` is false). The run-time choice of the warp's backend.
    fn row_simd(
        r: &Row<'_, Self>,
        out: &mut [&mut [Self]; 3],
        n: &mut WarpCounts,
        simd: bool,
    ) -> usize {
        #[cfg(target_arch = "x86_64")]
        if simd
            && r.simd_ok()
            && out.iter().all(|o| o.len() >= r.w)
            && crate::relight::kernel::simd_available()
        {
            // SAFETY: AVX2, FMA and F16C were detected (`simd_available`), `simd_ok` checked
            // the source and displacement sizes, and every output row holds `r.w` (all above).
            return unsafe { Self::avx_row(r, out, n) };
        }
        let _ = (r, out, n, simd);
        0
    }
}

impl Texel for f32 {
    #[inline]
    fn get(self, _: &[f32]) -> f32 {
        self
    }
    #[inline]
    fn put(v: f32) -> Self {
        v
    }
    /// # Safety
    /// As [`Texel::avx_row`].
    #[cfg(target_arch = "x86_64")]
    unsafe fn avx_row(r: &Row<'_, Self>, out: &mut [&mut [Self]; 3], n: &mut WarpCounts) -> usize {
        // SAFETY: this function's contract is `row_f32`'s.
        unsafe { avx2::row_f32(r, out, n) }
    }
}

impl Texel for f16 {
    #[inline]
    fn get(self, lut: &[f32]) -> f32 {
        lut[self.to_bits() as usize]
    }
    #[inline]
    fn put(v: f32) -> Self {
        f16::from_f32(v)
    }
    /// # Safety
    /// As [`Texel::avx_row`].
    #[cfg(target_arch = "x86_64")]
    unsafe fn avx_row(r: &Row<'_, Self>, out: &mut [&mut [Self]; 3], n: &mut WarpCounts) -> usize {
        // SAFETY: this function's contract is `row_f16`'s.
        unsafe { avx2::row_f16(r, out, n) }
    }
}

/// One output row's inputs: the source image, its size, the row and its displacements.
pub struct Row<'a, T> {
    /// The planar RGB source (`3 × w × h`).
    pub src: &'a [T],
    /// Width.
    pub w: usize,
    /// Height.
    pub h: usize,
    /// The output row.
    pub y: usize,
    /// Horizontal displacement of each output pixel (`w`).
    pub du: &'a [f32],
    /// Vertical displacement of each output pixel (`w`).
    pub dv: &'a [f32],
}

impl<T> Row<'_, T> {
    /// Whether the SIMD path's assumptions hold (a 2×2 stencil fits, sizes agree, indices fit
    /// in i32).
    fn simd_ok(&self) -> bool {
        self.w >= 2
            && self.h >= 2
            && self.du.len() >= self.w
            && self.dv.len() >= self.w
            && self.src.len() == 3 * self.w * self.h
            && self.src.len() < i32::MAX as usize / 2
    }
}

/// Warps the planar RGB image `src` (`3 × width × height` of `grid`) into `dst`:
/// `dst(x) = src(x + tau · F(x))`, bilinear.
///
/// # Errors
/// `src` or `dst` of the wrong size.
pub fn warp_planar<T: Texel>(
    src: &[T],
    grid: &FlowGrid,
    tau: f32,
    dst: &mut [T],
) -> Result<WarpCounts, WarpError> {
    warp_planar_with(src, grid, tau, dst, true)
}

/// [`warp_planar`], with the SIMD path allowed or not (tests compare the two).
///
/// # Errors
/// As [`warp_planar`].
pub(crate) fn warp_planar_with<T: Texel>(
    src: &[T],
    grid: &FlowGrid,
    tau: f32,
    dst: &mut [T],
    simd: bool,
) -> Result<WarpCounts, WarpError> {
    let (w, h) = (grid.width, grid.height);
    let plane = w * h;
    check_planar(0, src.len(), plane)?;
    check_planar(usize::MAX, dst.len(), plane)?;
    let lut = f16_table();
    let mut counts = WarpCounts {
        pixels: plane as u64,
        ..WarpCounts::default()
    };
    if tau == 0.0 || grid.is_zero() {
        dst.par_chunks_mut(w.max(1))
            .zip(src.par_chunks(w.max(1)))
            .for_each(|(d, s)| {
                for (d, s) in d.iter_mut().zip(s) {
                    *d = *s;
                }
            });
        return Ok(counts);
    }
    let (d0, rest) = dst.split_at_mut(plane);
    let (d1, d2) = rest.split_at_mut(plane);
    let all = grid.all_reliable();
    let rows = d0
        .par_chunks_mut(w)
        .zip(d1.par_chunks_mut(w))
        .zip(d2.par_chunks_mut(w))
        .enumerate()
        .with_min_len(ROWS_PER_TASK)
        .map_init(
            || (vec![0.0f32; w], vec![0.0f32; w], FieldRows::new(grid)),
            |(du, dv, field), (y, ((r0, r1), r2))| {
                field.row(y, tau, du, dv);
                let all_reliable = all || grid.row_reliable(y);
                let row = Row {
                    src,
                    w,
                    h,
                    y,
                    du,
                    dv,
                };
                one_row(&row, [r0, r1, r2], grid, all_reliable, lut, simd)
            },
        )
        .reduce(WarpCounts::default, |mut a, b| {
            a += b;
            a
        });
    counts.unreliable = rows.unreliable;
    counts.border = rows.border;
    counts.warped = rows.warped;
    Ok(counts)
}

/// [`warp_planar`] for several images along one field, image `i` by `taus[i]` into `dsts[i]`:
/// each output row's field is computed once for all of them ([`FieldRows::row`] at 1, then
/// scaled by each image's `tau`, which is bit for bit the row at that `tau`), so the result
/// is bit-identical to one [`warp_planar`] per image (tested). At a tracking-pair change the
/// reference warp re-aligns a window's photographs this way: the row set-up had been ~20% of
/// each warp.
///
/// # Errors
/// Counts that differ, or an image of the wrong size (its index; `usize::MAX`: an output).
pub fn warp_planar_many<T: Texel>(
    srcs: &[&[T]],
    grid: &FlowGrid,
    taus: &[f32],
    dsts: &mut [&mut [T]],
) -> Result<Vec<WarpCounts>, WarpError> {
    let (w, h) = (grid.width, grid.height);
    let plane = w * h;
    if srcs.len() != taus.len() || dsts.len() != taus.len() {
        return Err(WarpError::CountMismatch {
            photos: srcs.len(),
            coefs: dsts.len(),
            taus: taus.len(),
        });
    }
    for (i, (s, d)) in srcs.iter().zip(dsts.iter()).enumerate() {
        check_planar(i, s.len(), plane)?;
        check_planar(usize::MAX, d.len(), plane)?;
    }
    let mut counts = vec![
        WarpCounts {
            pixels: plane as u64,
            ..WarpCounts::default()
        };
        srcs.len()
    ];
    let zero = grid.is_zero();
    // Images that are copies (no displacement), then the rows of the others, image-minor.
    let mut moved: Vec<usize> = Vec::with_capacity(srcs.len());
    let mut rows: Vec<Vec<[&mut [T]; 3]>> = (0..h).map(|_| Vec::new()).collect();
    for (i, d) in dsts.iter_mut().enumerate() {
        if taus[i] == 0.0 || zero {
            d.copy_from_slice(srcs[i]);
            continue;
        }
        moved.push(i);
        let (d0, rest) = d.split_at_mut(plane);
        let (d1, d2) = rest.split_at_mut(plane);
        for (y, ((r0, r1), r2)) in d0
            .chunks_mut(w)
            .zip(d1.chunks_mut(w))
            .zip(d2.chunks_mut(w))
            .enumerate()
        {
            rows[y].push([r0, r1, r2]);
        }
    }
    if moved.is_empty() {
        return Ok(counts);
    }
    let lut = f16_table();
    let all = grid.all_reliable();
    let per_row: Vec<Vec<WarpCounts>> = rows
        .into_par_iter()
        .enumerate()
        .with_min_len(ROWS_PER_TASK)
        .map_init(
            || {
                (
                    [
                        vec![0.0f32; w],
                        vec![0.0f32; w],
                        vec![0.0f32; w],
                        vec![0.0f32; w],
                    ],
                    FieldRows::new(grid),
                )
            },
            |([du1, dv1, du, dv], field), (y, outs)| {
                field.row(y, 1.0, du1, dv1);
                let all_reliable = all || grid.row_reliable(y);
                outs.into_iter()
                    .zip(&moved)
                    .map(|(out, &i)| {
                        let tau = taus[i];
                        for (d, s) in du.iter_mut().zip(du1.iter()) {
                            *d = tau * s;
                        }
                        for (d, s) in dv.iter_mut().zip(dv1.iter()) {
                            *d = tau * s;
                        }
                        let row = Row {
                            src: srcs[i],
                            w,
                            h,
                            y,
                            du,
                            dv,
                        };
                        one_row(&row, out, grid, all_reliable, lut, true)
                    })
                    .collect()
            },
        )
        .collect();
    for row in per_row {
        for (n, &i) in row.iter().zip(&moved) {
            counts[i].unreliable += n.unreliable;
            counts[i].border += n.border;
            counts[i].warped += n.warped;
        }
    }
    Ok(counts)
}

/// One output row: the SIMD blocks where the row's grid cells are all reliable, then the
/// portable path for the rest (and for every pixel of a row with an unreliable cell).
#[inline]
fn one_row<T: Texel>(
    row: &Row<'_, T>,
    mut out: [&mut [T]; 3],
    grid: &FlowGrid,
    all_reliable: bool,
    lut: &[f32],
    simd: bool,
) -> WarpCounts {
    let mut n = WarpCounts::default();
    let done = if all_reliable {
        T::row_simd(row, &mut out, &mut n, simd)
    } else {
        0
    };
    let y = row.y;
    warp_row(row, done, lut, out, &mut n, |x| {
        all_reliable || grid.reliable_at(x, y)
    });
    n
}

/// Pixels `from..w` of one output row of [`warp_planar`] (portable).
#[inline]
fn warp_row<T: Texel>(
    r: &Row<'_, T>,
    from: usize,
    lut: &[f32],
    out: [&mut [T]; 3],
    n: &mut WarpCounts,
    reliable: impl Fn(usize) -> bool,
) {
    let (src, w, h, y, du, dv) = (r.src, r.w, r.h, r.y, r.du, r.dv);
    let plane = w * h;
    let (xmax, ymax) = ((w - 1) as f32, (h - 1) as f32);
    let [o0, o1, o2] = out;
    for x in from..w {
        let (sx, sy) = (x as f32 + du[x], y as f32 + dv[x]);
        let inside = (0.0..=xmax).contains(&sx) && (0.0..=ymax).contains(&sy);
        let ok = reliable(x);
        let i = y * w + x;
        if !(inside && ok) {
            if ok {
                n.border += 1;
            } else {
                n.unreliable += 1;
            }
            o0[x] = src[i];
            o1[x] = src[plane + i];
            o2[x] = src[2 * plane + i];
            continue;
        }
        n.warped += 1;
        let (t, fx, fy) = stencil(sx, sy, w, h);
        let tap = |o: usize| blend(t.map(|k| src[o + k].get(lut)), fx, fy);
        o0[x] = T::put(tap(0));
        o1[x] = T::put(tap(plane));
        o2[x] = T::put(tap(2 * plane));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn image(w: usize, h: usize) -> Vec<f32> {
        (0..3 * w * h)
            .map(|i| {
                let (c, p) = (i / (w * h), i % (w * h));
                let (x, y) = ((p % w) as f32, (p / w) as f32);
                1.0 + 0.3 * c as f32 + 0.5 * (0.3 * x).sin() * (0.2 * y).cos()
            })
            .collect()
    }

    fn uniform(w: usize, h: usize, u: f32, v: f32) -> FlowGrid {
        let mut g = FlowGrid::zero(w, h, w.div_ceil(4), h.div_ceil(4));
        g.u.data.iter_mut().for_each(|d| *d = u);
        g.v.data.iter_mut().for_each(|d| *d = v);
        g
    }

    /// The batched warp is bit for bit one warp per image, with the SIMD rows, a copy at
    /// `tau = 0`, and rows whose grid cells failed the reliability check.
    #[test]
    fn the_batched_warp_is_bit_identical_to_one_warp_per_image() {
        let (w, h) = (67, 41);
        let src = image(w, h);
        let other: Vec<f32> = src.iter().map(|v| 2.0 - 0.7 * v).collect();
        for unreliable in [false, true] {
            let mut g = FlowGrid::zero(w, h, w.div_ceil(4), h.div_ceil(4));
            for (i, (u, v)) in g.u.data.iter_mut().zip(&mut g.v.data).enumerate() {
                *u = 2.5 * ((i as f32) * 0.31).sin() + 0.7;
                *v = -1.3 * ((i as f32) * 0.17).cos();
            }
            if unreliable {
                g.reliable[5] = false;
            }
            let taus = [-0.8f32, 0.0, 0.35, -1.6];
            let srcs: Vec<&[f32]> = vec![&src, &other, &other, &src];
            let mut outs = vec![vec![0.0f32; src.len()]; taus.len()];
            let mut views: Vec<&mut [f32]> = outs.iter_mut().map(Vec::as_mut_slice).collect();
            let got = warp_planar_many(&srcs, &g, &taus, &mut views).unwrap();
            for (i, tau) in taus.iter().enumerate() {
                let mut want = vec![0.0f32; src.len()];
                let n = warp_planar(srcs[i], &g, *tau, &mut want).unwrap();
                assert_eq!(n, got[i], "image {i}");
                assert!(
                    want.iter()
                        .zip(&outs[i])
                        .all(|(a, b)| a.to_bits() == b.to_bits()),
                    "image {i}, unreliable cells {unreliable}"
                );
            }
        }
        let mut short = vec![0.0f32; 3];
        let mut views: Vec<&mut [f32]> = vec![&mut short];
        assert!(warp_planar_many(&[&src], &uniform(w, h, 1.0, 0.0), &[0.5], &mut views).is_err());
    }

    #[test]
    fn zero_tau_or_zero_flow_copies_exactly() {
        let (w, h) = (13, 9);
        let src = image(w, h);
        let mut dst = vec![0.0f32; src.len()];
        let n = warp_planar(&src, &uniform(w, h, 1.5, 0.5), 0.0, &mut dst).unwrap();
        assert_eq!(dst, src);
        assert_eq!(n.warped, 0);
        let n = warp_planar(&src, &uniform(w, h, 0.0, 0.0), 0.8, &mut dst).unwrap();
        assert_eq!(dst, src);
        assert_eq!(n.warped, 0);
    }

    #[test]
    fn an_integer_shift_moves_pixels_and_counts_the_border() {
        let (w, h) = (16, 12);
        let src = image(w, h);
        let mut dst = vec![0.0f32; src.len()];
        // τ F = (2, −1): dst(x, y) = src(x + 2, y − 1).
        let n = warp_planar(&src, &uniform(w, h, 4.0, -2.0), 0.5, &mut dst).unwrap();
        let plane = w * h;
        for c in 0..3 {
            for y in 0..h {
                for x in 0..w {
                    let got = dst[c * plane + y * w + x];
                    let want = if x + 2 < w && y >= 1 {
                        src[c * plane + (y - 1) * w + x + 2]
                    } else {
                        src[c * plane + y * w + x]
                    };
                    assert!((got - want).abs() < 1e-6, "{c} {x} {y}: {got} vs {want}");
                }
            }
        }
        // Outside: the last two columns and the first row.
        assert_eq!(n.border, (2 * h + w - 2) as u64);
        assert_eq!(n.warped + n.border, plane as u64);
    }

    #[test]
    fn a_warp_and_its_inverse_return_a_smooth_image() {
        // Budget: bilinear interpolation of a band-limited image (frequencies ≤ 0.3 rad/px)
        // twice at fractional offsets loses at most a few per cent of its amplitude; 2% of the
        // mean here.
        let (w, h) = (40, 32);
        let src = image(w, h);
        let g = uniform(w, h, 1.3, 0.7);
        let mut a = vec![0.0f32; src.len()];
        let mut b = vec![0.0f32; src.len()];
        warp_planar(&src, &g, 1.0, &mut a).unwrap();
        warp_planar(&a, &g, -1.0, &mut b).unwrap();
        let plane = w * h;
        for c in 0..3 {
            for y in 3..h - 3 {
                for x in 3..w - 3 {
                    let i = c * plane + y * w + x;
                    assert!((b[i] - src[i]).abs() < 0.02 * 1.3, "{c} {x} {y}");
                }
            }
        }
    }

    #[test]
    fn the_simd_rows_match_the_portable_rows() {
        // A non-uniform field with samples outside the image and a NaN: the SIMD path differs
        // from the portable one only by FMA rounding (a few ulps of the blended values) and,
        // for f16, by at most one f16 rounding step of that.
        let (w, h) = (53, 19);
        let src = image(w, h);
        let s16: Vec<f16> = src.iter().map(|&v| f16::from_f32(v)).collect();
        let mut g = FlowGrid::zero(w, h, 7, 5);
        for (i, (u, v)) in g.u.data.iter_mut().zip(&mut g.v.data).enumerate() {
            *u = 6.0 * ((i as f32) * 0.7).sin();
            *v = 4.0 * ((i as f32) * 0.3).cos();
        }
        g.u.data[3] = f32::NAN;
        // And a smooth field, whose blocks take the window path.
        let mut smooth = FlowGrid::zero(w, h, 7, 5);
        for (i, (u, v)) in smooth.u.data.iter_mut().zip(&mut smooth.v.data).enumerate() {
            *u = 2.3 + 0.05 * i as f32;
            *v = -1.1 + 0.02 * i as f32;
        }
        // A nearly horizontal flow: the vertical displacement hovers around 0 (and, at tau 2,
        // around ±0.01), so blocks' stencil rows flip between two neighbours: the three-row
        // window path.
        let mut level = FlowGrid::zero(w, h, 7, 5);
        for (i, (u, v)) in level.u.data.iter_mut().zip(&mut level.v.data).enumerate() {
            *u = 1.7 + 0.04 * i as f32;
            *v = 0.004 * ((i as f32) * 1.3).sin();
        }
        // A uniform fractional shift: every block's taps are consecutive columns (the straight
        // window: two plain loads per row, no permutes).
        let mut uniform = FlowGrid::zero(w, h, 7, 5);
        for (u, v) in uniform.u.data.iter_mut().zip(&mut uniform.v.data) {
            (*u, *v) = (1.4, 0.3);
        }
        for (g, tau) in [
            (&uniform, 1.0),
            (&uniform, -1.0),
            (&g, 1.0f32),
            (&g, -0.6),
            (&g, 2.5),
            (&smooth, 1.0),
            (&smooth, -0.7),
            (&level, 1.0),
            (&level, -2.0),
        ] {
            let (mut a, mut b) = (vec![0.0f32; src.len()], vec![0.0f32; src.len()]);
            let na = warp_planar_with(&src, g, tau, &mut a, true).unwrap();
            let nb = warp_planar_with(&src, g, tau, &mut b, false).unwrap();
            assert_eq!(na, nb, "counts, tau {tau}");
            for (i, (p, q)) in a.iter().zip(&b).enumerate() {
                assert!(
                    (p - q).abs() <= 1e-5 * q.abs().max(1.0),
                    "f32 {i}: {p} vs {q}"
                );
            }
            let (mut a, mut b) = (vec![f16::ZERO; src.len()], vec![f16::ZERO; src.len()]);
            let na = warp_planar_with(&s16, g, tau, &mut a, true).unwrap();
            let nb = warp_planar_with(&s16, g, tau, &mut b, false).unwrap();
            assert_eq!(na, nb, "counts, tau {tau}");
            for (i, (p, q)) in a.iter().zip(&b).enumerate() {
                let (p, q) = (p.to_f32(), q.to_f32());
                assert!((p - q).abs() <= q.abs() / 1024.0, "f16 {i}: {p} vs {q}");
            }
        }
    }

    /// The plain blocks (consecutive columns, at most one step, one top row, all inside) give
    /// the same bits as the general AVX2 blocks would: on smooth fields most blocks are plain,
    /// on the rough one and near the border few are, and every row is compared whole.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn the_plain_blocks_are_bit_identical_to_the_general_blocks() {
        if !crate::relight::kernel::simd_available() {
            return;
        }
        let (w, h) = (64, 24);
        let src = image(w, h);
        let s16: Vec<f16> = src.iter().map(|&v| f16::from_f32(v)).collect();
        let mut rough = FlowGrid::zero(w, h, 8, 6);
        let mut smooth = FlowGrid::zero(w, h, 8, 6);
        for (i, ((u, v), (su, sv))) in rough
            .u
            .data
            .iter_mut()
            .zip(&mut rough.v.data)
            .zip(smooth.u.data.iter_mut().zip(&mut smooth.v.data))
            .enumerate()
        {
            (*u, *v) = (
                6.0 * ((i as f32) * 0.7).sin(),
                4.0 * ((i as f32) * 0.3).cos(),
            );
            (*su, *sv) = (2.3 + 0.05 * i as f32, -0.6 + 0.02 * i as f32);
        }
        let (mut plains, mut steps) = (0, 0);
        for (g, tau) in [
            (&smooth, 1.0f32),
            (&smooth, -0.7),
            (&rough, 1.0),
            (&rough, -2.0),
        ] {
            let mut field = FieldRows::new(g);
            let (mut du, mut dv) = (vec![0.0f32; w], vec![0.0f32; w]);
            for y in 0..h {
                field.row(y, tau, &mut du, &mut dv);
                let r32 = Row {
                    src: &src[..],
                    w,
                    h,
                    y,
                    du: &du,
                    dv: &dv,
                };
                let r16 = Row {
                    src: &s16[..],
                    w,
                    h,
                    y,
                    du: &du,
                    dv: &dv,
                };
                let mut o32 = [[0.0f32; 64]; 6];
                let mut o16 = [[f16::ZERO; 64]; 6];
                let (mut n, mut m) = (WarpCounts::default(), WarpCounts::default());
                assert!(r32.simd_ok() && r16.simd_ok());
                // SAFETY: AVX2/FMA/F16C were detected above; both rows pass `simd_ok` (just
                // asserted), every output row holds `w` = 64, and `x + 8 <= w` for `plain`.
                unsafe {
                    let [a0, a1, a2, b0, b1, b2] = &mut o32;
                    avx2::row_f32_with::<true>(&r32, &mut [a0, a1, a2], &mut n);
                    avx2::row_f32_with::<false>(&r32, &mut [b0, b1, b2], &mut m);
                    let [a0, a1, a2, b0, b1, b2] = &mut o16;
                    avx2::row_f16_with::<true>(&r16, &mut [a0, a1, a2], &mut n);
                    avx2::row_f16_with::<false>(&r16, &mut [b0, b1, b2], &mut m);
                    for x in (0..w).step_by(8) {
                        if let Some(p) = avx2::plain(&r32, x) {
                            plains += 1;
                            steps += usize::from(p.step.is_some());
                        }
                    }
                }
                assert_eq!(n, m, "counts, row {y} tau {tau}");
                for c in 0..3 {
                    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                    assert_eq!(bits(&o32[c]), bits(&o32[c + 3]), "f32 row {y} tau {tau}");
                    assert_eq!(o16[c], o16[c + 3], "f16 row {y} tau {tau}");
                }
            }
        }
        // The smooth field's blocks are mostly plain, some past a step: both fast paths ran.
        assert!(plains > 2 * h * w / 8 / 2, "{plains} plain blocks");
        assert!(steps > 0, "no plain block with a step");
    }

    #[test]
    fn f16_warps_match_f32_warps_to_half_precision() {
        let (w, h) = (21, 17);
        let src = image(w, h);
        let s16: Vec<f16> = src.iter().map(|&v| f16::from_f32(v)).collect();
        let g = uniform(w, h, 0.37, -0.81);
        let mut a = vec![0.0f32; src.len()];
        let mut b = vec![f16::ZERO; src.len()];
        warp_planar(&src, &g, 1.0, &mut a).unwrap();
        warp_planar(&s16, &g, 1.0, &mut b).unwrap();
        // Two roundings to f16 (input, output): 2 × 2^-11 relative.
        for (p, q) in a.iter().zip(&b) {
            assert!((p - q.to_f32()).abs() <= 2.0 * p.abs() / 2048.0, "{p} {q}");
        }
    }
}
