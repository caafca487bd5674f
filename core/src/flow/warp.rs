//! One bilinear warp of a planar RGB image along a [`FlowGrid`]: `dst(x) = src(x + τ F(x))`.
//! The reference-instant compensation ([`crate::process::compensate`]) builds on it: relighting
//! is linear, so instead of sampling all N photographs along the flow for every output frame
//! ([`super::relight_compensated`]), each photograph is warped once to a reference instant (the
//! newest tracking frame), the aligned photographs are relit by the plain kernel, and the relit
//! frame is warped once to the step's instant. In sliding demux a photograph serves N steps,
//! so a step costs about three warps instead of N.
//!
//! A sample that would fall outside the image, or a pixel whose grid cell failed the
//! forward–backward check, takes the unwarped pixel; both are counted. With `τ = 0` or a zero
//! field the warp is an exact copy.

use super::grid::FieldRows;
use super::{blend, check_planar, f16_table, stencil, FlowGrid, WarpCounts, WarpError};
use half::f16;
use rayon::prelude::*;

/// The fewest consecutive rows a warp task takes: the field's grid rows are upsampled once per
/// run of rows that read them ([`FieldRows`]), 8 rows per grid row at an eighth.
const ROWS_PER_TASK: usize = 16;

/// A sample type the warp reads and writes.
pub trait Texel: Copy + Send + Sync + 'static {
    /// The value as f32 (`lut`: the f16 table, unused by f32).
    fn get(self, lut: &[f32]) -> f32;
    /// The value from f32 (rounded to nearest).
    fn put(v: f32) -> Self;
    /// The AVX2 row.
    ///
    /// # Safety
    /// AVX2, FMA and F16C; `r.simd_ok()`.
    #[cfg(target_arch = "x86_64")]
    unsafe fn avx_row(r: &Row<'_, Self>, out: &mut [&mut [Self]; 3], n: &mut WarpCounts) -> usize;
    /// The SIMD path of one output row ([`Row`]): writes pixels `0..k` and returns `k`, a
    /// multiple of 8 (0 where the CPU has no AVX2/FMA/F16C, or `simd` is false).
    fn row_simd(
        r: &Row<'_, Self>,
        out: &mut [&mut [Self]; 3],
        n: &mut WarpCounts,
        simd: bool,
    ) -> usize {
        #[cfg(target_arch = "x86_64")]
        if simd && r.simd_ok() && crate::relight::kernel::simd_available() {
            // SAFETY: the CPU has AVX2, FMA and F16C; `simd_ok` checked the sizes.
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
    #[cfg(target_arch = "x86_64")]
    unsafe fn avx_row(r: &Row<'_, Self>, out: &mut [&mut [Self]; 3], n: &mut WarpCounts) -> usize {
        avx::row_f32(r, out, n)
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
    #[cfg(target_arch = "x86_64")]
    unsafe fn avx_row(r: &Row<'_, Self>, out: &mut [&mut [Self]; 3], n: &mut WarpCounts) -> usize {
        avx::row_f16(r, out, n)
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
pub fn warp_planar_with<T: Texel>(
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

#[cfg(target_arch = "x86_64")]
pub(crate) mod avx {
    //! The AVX2 row: 8 pixels at a time. Where the eight stencils' top rows are one row or
    //! two neighbours and their columns lie within a 16-sample window (a smooth flow), the taps
    //! are permuted out of two window loads per channel and window row (two rows, or three);
    //! elsewhere they are gathered (f16: one 32-bit gather fetches a tap and
    //! its right neighbour). FMA blends; the unwarped pixel is blended in where the sample
    //! falls outside.
    use super::{Row, WarpCounts};
    use half::f16;
    use std::arch::x86_64::*;

    /// Eight pixels' stencils: the top-left taps' column and row, their gather indices, the
    /// fractions, and the inside mask.
    pub(crate) struct Block {
        pub(crate) ix: __m256i,
        pub(crate) iy: __m256i,
        pub(crate) idx: __m256i,
        pub(crate) fx: __m256,
        pub(crate) fy: __m256,
        pub(crate) inside: __m256,
    }

    /// Where eight stencils' taps fall: a 16-column window starting at column `x0` (lane
    /// offsets `oa`, and `ob = oa + 1` for the right taps) over the rows from `y0`. `up` is
    /// `None` when every stencil's top row is `y0` (two window rows), else the lanes whose top
    /// row is `y0 + 1` (three window rows): a nearly horizontal flow's vertical displacement
    /// hovers around an integer, and its stencils' rows flip between two neighbours within a
    /// block, which sent every such block to the gathers.
    pub(crate) struct Window {
        pub(crate) x0: usize,
        y0: usize,
        oa: __m256i,
        ob: __m256i,
        up: Option<__m256>,
        /// Lane `i`'s left tap is column `x0 + i` (`oa` is 0..8): the taps are two plain loads
        /// at `x0` and `x0 + 1`, no permutes (a smooth flow whose horizontal displacement has
        /// the same integer part across the block, the usual case).
        straight: bool,
    }

    /// The smallest and largest of eight lanes.
    #[target_feature(enable = "avx2,fma,f16c")]
    #[inline]
    unsafe fn min_max(v: __m256i) -> (i32, i32) {
        let swap = _mm256_permute2x128_si256::<1>(v, v);
        let (mut lo, mut hi) = (_mm256_min_epi32(v, swap), _mm256_max_epi32(v, swap));
        lo = _mm256_min_epi32(lo, _mm256_shuffle_epi32::<0b01_00_11_10>(lo));
        hi = _mm256_max_epi32(hi, _mm256_shuffle_epi32::<0b01_00_11_10>(hi));
        lo = _mm256_min_epi32(lo, _mm256_shuffle_epi32::<0b10_11_00_01>(lo));
        hi = _mm256_max_epi32(hi, _mm256_shuffle_epi32::<0b10_11_00_01>(hi));
        (_mm256_cvtsi256_si32(lo), _mm256_cvtsi256_si32(hi))
    }

    /// The [`Window`] of a block when its stencils' top rows span at most two adjacent rows and
    /// their columns lie within 8 of the first lane's (smooth flow; the window must end inside
    /// the row), else `None` (gather instead).
    #[target_feature(enable = "avx2,fma,f16c")]
    #[inline]
    pub(crate) unsafe fn window(b: &Block, w: usize) -> Option<Window> {
        let (ylo, yhi) = min_max(b.iy);
        let x0 = _mm256_cvtsi256_si32(b.ix);
        let o = _mm256_sub_epi32(b.ix, _mm256_set1_epi32(x0));
        let bad = _mm256_or_si256(
            _mm256_cmpgt_epi32(_mm256_setzero_si256(), o),
            _mm256_cmpgt_epi32(o, _mm256_set1_epi32(8)),
        );
        if yhi - ylo > 1 || _mm256_movemask_epi8(bad) != 0 || x0 as usize + 16 > w {
            return None;
        }
        // Lanes with top row `ylo + 1` exist only below the last row pair (taps are clamped to
        // `h − 2`), so the third window row `ylo + 2` is inside the image.
        let up = (yhi > ylo)
            .then(|| _mm256_castsi256_ps(_mm256_cmpgt_epi32(b.iy, _mm256_set1_epi32(ylo))));
        let lanes = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
        let straight = _mm256_movemask_epi8(_mm256_cmpeq_epi32(o, lanes)) == -1;
        Some(Window {
            x0: x0 as usize,
            y0: ylo as usize,
            oa: o,
            ob: _mm256_add_epi32(o, _mm256_set1_epi32(1)),
            up,
            straight,
        })
    }

    /// The bilinear blend from window rows: `rows(k)` gives the left and right taps of window
    /// row `y0 + k`.
    #[target_feature(enable = "avx2,fma,f16c")]
    #[inline]
    pub(crate) unsafe fn from_window(
        wd: &Window,
        b: &Block,
        rows: impl Fn(usize) -> (__m256, __m256),
    ) -> __m256 {
        let ((a0, b0), (a1, b1)) = (rows(wd.y0), rows(wd.y0 + 1));
        match wd.up {
            None => bilinear(a0, b0, a1, b1, b.fx, b.fy),
            Some(up) => {
                let (a2, b2) = rows(wd.y0 + 2);
                bilinear(
                    _mm256_blendv_ps(a0, a1, up),
                    _mm256_blendv_ps(b0, b1, up),
                    _mm256_blendv_ps(a1, a2, up),
                    _mm256_blendv_ps(b1, b2, up),
                    b.fx,
                    b.fy,
                )
            }
        }
    }

    /// The left and right taps of one f32 window row starting at `p` (column `wd.x0`): two
    /// plain loads for a straight window, else a 16-sample load and the lane picks. Shared by
    /// the f32 warp rows and the grid's move to an instant ([`crate::flow::grid`]).
    #[target_feature(enable = "avx2,fma,f16c")]
    #[inline]
    pub(crate) unsafe fn taps_f32(wd: &Window, p: *const f32) -> (__m256, __m256) {
        if wd.straight {
            return (_mm256_loadu_ps(p), _mm256_loadu_ps(p.add(1)));
        }
        let (w0, w1) = (_mm256_loadu_ps(p), _mm256_loadu_ps(p.add(8)));
        (pick(w0, w1, wd.oa), pick(w0, w1, wd.ob))
    }

    /// Lanes `o` of the 16-sample window `w0 | w1` (`o` in 0..16).
    #[target_feature(enable = "avx2,fma,f16c")]
    #[inline]
    unsafe fn pick(w0: __m256, w1: __m256, o: __m256i) -> __m256 {
        let hi = _mm256_castsi256_ps(_mm256_cmpgt_epi32(o, _mm256_set1_epi32(7)));
        _mm256_blendv_ps(
            _mm256_permutevar8x32_ps(w0, o),
            _mm256_permutevar8x32_ps(w1, o),
            hi,
        )
    }

    /// A plain block's taps: the source offset `iy · w + k` of lane 0's left tap when every
    /// lane's is one column further (`k` the block's smallest column offset), `step` the lanes
    /// whose taps are one column further still (`None`: none), and the fractions.
    pub(crate) struct Plain {
        pub(crate) at: usize,
        pub(crate) step: Option<__m256>,
        pub(crate) fx: __m256,
        pub(crate) fy: __m256,
    }

    /// The plain block: where the eight stencils share their top row `iy` and lane `i`'s left
    /// tap is column `k + i` or, past a step in the horizontal displacement's integer part,
    /// `k + i + 1`, all inside the image with the right and lower taps too (a smooth flow, the
    /// usual case: 99% of the motion bench's blocks), returns the taps' place ([`Plain`]). Each
    /// tap is then one plain load (or, past a step, a blend of two neighbouring loads), and
    /// every result is bit for bit the one [`setup`] and [`window`] would give: inside the
    /// image the clamps are identities, so the fractions and taps are the same. A NaN or huge
    /// displacement converts to `i32::MIN` and fails the checks.
    #[target_feature(enable = "avx2,fma,f16c")]
    #[inline]
    pub(crate) unsafe fn plain<T>(r: &Row<'_, T>, x: usize) -> Option<Plain> {
        let lanes = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
        let sx = _mm256_add_ps(
            _mm256_add_ps(_mm256_set1_ps(x as f32), _mm256_cvtepi32_ps(lanes)),
            _mm256_loadu_ps(r.du.as_ptr().add(x)),
        );
        let sy = _mm256_add_ps(
            _mm256_set1_ps(r.y as f32),
            _mm256_loadu_ps(r.dv.as_ptr().add(x)),
        );
        let (x0, y0) = (_mm256_floor_ps(sx), _mm256_floor_ps(sy));
        let (ix, iy) = (_mm256_cvtps_epi32(x0), _mm256_cvtps_epi32(y0));
        // Lane i's column less i: one value (no step) or two neighbours (one step).
        let k = _mm256_sub_epi32(ix, lanes);
        let (k0, iy0) = (_mm256_cvtsi256_si32(k), _mm256_cvtsi256_si32(iy));
        if _mm256_movemask_epi8(_mm256_cmpeq_epi32(iy, _mm256_set1_epi32(iy0))) != -1 {
            return None;
        }
        let (lo, step) = if _mm256_movemask_epi8(_mm256_cmpeq_epi32(k, _mm256_set1_epi32(k0))) == -1
        {
            (k0, None)
        } else {
            let (lo, hi) = min_max(k);
            // In i64: a NaN or huge lane converts to i32::MIN, and the difference would
            // overflow i32.
            if i64::from(hi) - i64::from(lo) != 1 {
                return None;
            }
            let up = _mm256_cmpgt_epi32(k, _mm256_set1_epi32(lo));
            (lo, Some(_mm256_castsi256_ps(up)))
        };
        // Left taps from column lo ≥ 0 to lo + 7 (+ 1 past a step) ≤ w − 2, the loads to
        // lo + 9 (+ 1) ≤ w − 1; top row from 0 to h − 2.
        let reach = 9 + usize::from(step.is_some());
        let fits = lo >= 0 && iy0 >= 0 && (lo as usize) + reach <= r.w && (iy0 as usize) + 2 <= r.h;
        if !fits {
            return None;
        }
        Some(Plain {
            at: iy0 as usize * r.w + lo as usize,
            step,
            fx: _mm256_sub_ps(sx, x0),
            fy: _mm256_sub_ps(sy, y0),
        })
    }

    /// The bilinear blend of a [`Plain`] block, `ld(k)` loading eight samples from offset `k`
    /// past its first tap.
    #[target_feature(enable = "avx2,fma,f16c")]
    #[inline]
    pub(crate) unsafe fn plain_blend(p: &Plain, w: usize, ld: impl Fn(usize) -> __m256) -> __m256 {
        match p.step {
            None => bilinear(ld(0), ld(1), ld(w), ld(w + 1), p.fx, p.fy),
            Some(m) => {
                let row = |o: usize| {
                    let (a, b, c) = (ld(o), ld(o + 1), ld(o + 2));
                    (_mm256_blendv_ps(a, b, m), _mm256_blendv_ps(b, c, m))
                };
                let ((a, b), (c, d)) = (row(0), row(w));
                bilinear(a, b, c, d, p.fx, p.fy)
            }
        }
    }

    /// The stencils of pixels `x..x + 8`.
    #[target_feature(enable = "avx2,fma,f16c")]
    #[inline]
    unsafe fn setup<T>(r: &Row<'_, T>, x: usize) -> Block {
        let (xmax, ymax) = (
            _mm256_set1_ps((r.w - 1) as f32),
            _mm256_set1_ps((r.h - 1) as f32),
        );
        let zero = _mm256_setzero_ps();
        let lane = _mm256_setr_ps(0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0);
        let sx = _mm256_add_ps(
            _mm256_add_ps(_mm256_set1_ps(x as f32), lane),
            _mm256_loadu_ps(r.du.as_ptr().add(x)),
        );
        let sy = _mm256_add_ps(
            _mm256_set1_ps(r.y as f32),
            _mm256_loadu_ps(r.dv.as_ptr().add(x)),
        );
        // Ordered compares: a NaN displacement is outside.
        let inside = _mm256_and_ps(
            _mm256_and_ps(
                _mm256_cmp_ps::<_CMP_GE_OQ>(sx, zero),
                _mm256_cmp_ps::<_CMP_LE_OQ>(sx, xmax),
            ),
            _mm256_and_ps(
                _mm256_cmp_ps::<_CMP_GE_OQ>(sy, zero),
                _mm256_cmp_ps::<_CMP_LE_OQ>(sy, ymax),
            ),
        );
        // max(NaN, 0) is 0 (the second operand): clamped coordinates index inside the image.
        let cx = _mm256_min_ps(_mm256_max_ps(sx, zero), xmax);
        let cy = _mm256_min_ps(_mm256_max_ps(sy, zero), ymax);
        let x0 = _mm256_min_ps(_mm256_floor_ps(cx), _mm256_set1_ps((r.w - 2) as f32));
        let y0 = _mm256_min_ps(_mm256_floor_ps(cy), _mm256_set1_ps((r.h - 2) as f32));
        let (ix, iy) = (_mm256_cvtps_epi32(x0), _mm256_cvtps_epi32(y0));
        Block {
            ix,
            iy,
            idx: _mm256_add_epi32(_mm256_mullo_epi32(iy, _mm256_set1_epi32(r.w as i32)), ix),
            fx: _mm256_sub_ps(cx, x0),
            fy: _mm256_sub_ps(cy, y0),
            inside,
        }
    }

    #[target_feature(enable = "avx2,fma,f16c")]
    #[inline]
    unsafe fn bilinear(
        a: __m256,
        b: __m256,
        c: __m256,
        d: __m256,
        fx: __m256,
        fy: __m256,
    ) -> __m256 {
        let top = _mm256_fmadd_ps(fx, _mm256_sub_ps(b, a), a);
        let bot = _mm256_fmadd_ps(fx, _mm256_sub_ps(d, c), c);
        _mm256_fmadd_ps(fy, _mm256_sub_ps(bot, top), top)
    }

    /// The two f16 taps packed in each 32-bit lane, as f32 (left, right).
    #[target_feature(enable = "avx2,fma,f16c")]
    #[inline]
    unsafe fn split_f16(g: __m256i) -> (__m256, __m256) {
        let lo = _mm256_and_si256(g, _mm256_set1_epi32(0xFFFF));
        let hi = _mm256_srli_epi32::<16>(g);
        // Per 128-bit lane: lo 0-3, hi 0-3 | lo 4-7, hi 4-7; then qwords 0, 2, 1, 3.
        let p = _mm256_permute4x64_epi64::<0b11_01_10_00>(_mm256_packus_epi32(lo, hi));
        (
            _mm256_cvtph_ps(_mm256_castsi256_si128(p)),
            _mm256_cvtph_ps(_mm256_extracti128_si256::<1>(p)),
        )
    }

    fn count(n: &mut WarpCounts, inside: __m256) {
        // SAFETY: SSE (movemask) is baseline on x86-64 and AVX is implied by the callers.
        let k = u64::from(unsafe { _mm256_movemask_ps(inside) }.count_ones());
        n.warped += k;
        n.border += 8 - k;
    }

    /// # Safety
    /// AVX2, FMA and F16C; `r.simd_ok()`.
    #[target_feature(enable = "avx2,fma,f16c")]
    pub unsafe fn row_f16(
        r: &Row<'_, f16>,
        out: &mut [&mut [f16]; 3],
        n: &mut WarpCounts,
    ) -> usize {
        row_f16_with::<true>(r, out, n)
    }

    /// [`row_f16`], with the plain blocks ([`plain`]) taken or not (`PLAIN`; a test checks
    /// that both give the same bits).
    ///
    /// # Safety
    /// As [`row_f16`].
    #[target_feature(enable = "avx2,fma,f16c")]
    pub(crate) unsafe fn row_f16_with<const PLAIN: bool>(
        r: &Row<'_, f16>,
        out: &mut [&mut [f16]; 3],
        n: &mut WarpCounts,
    ) -> usize {
        let plane = r.w * r.h;
        let wv = _mm256_set1_epi32(r.w as i32);
        let end = r.w / 8 * 8;
        let mut plains = 0u64;
        for x in (0..end).step_by(8) {
            if let Some(p) = PLAIN.then(|| plain(r, x)).flatten() {
                for (c, o) in out.iter_mut().enumerate() {
                    let q = r.src.as_ptr().add(c * plane + p.at).cast::<u16>();
                    let ld = |k: usize| _mm256_cvtph_ps(_mm_loadu_si128(q.add(k).cast()));
                    let v = plain_blend(&p, r.w, ld);
                    _mm_storeu_si128(
                        o.as_mut_ptr().add(x).cast::<__m128i>(),
                        _mm256_cvtps_ph::<_MM_FROUND_TO_NEAREST_INT>(v),
                    );
                }
                plains += 1;
                continue;
            }
            let b = setup(r, x);
            let win = window(&b, r.w);
            // Every sample inside (the usual case): the unwarped pixel is not needed.
            let all_inside = _mm256_movemask_ps(b.inside) == 0xFF;
            let idx1 = _mm256_add_epi32(b.idx, wv);
            for (c, o) in out.iter_mut().enumerate() {
                let base = r.src.as_ptr().add(c * plane).cast::<u16>();
                let v = if let Some(wd) = &win {
                    from_window(wd, &b, |yy| {
                        let q = base.add(yy * r.w + wd.x0);
                        if wd.straight {
                            return (
                                _mm256_cvtph_ps(_mm_loadu_si128(q.cast::<__m128i>())),
                                _mm256_cvtph_ps(_mm_loadu_si128(q.add(1).cast::<__m128i>())),
                            );
                        }
                        let p = _mm256_loadu_si256(q.cast::<__m256i>());
                        let (w0, w1) = (
                            _mm256_cvtph_ps(_mm256_castsi256_si128(p)),
                            _mm256_cvtph_ps(_mm256_extracti128_si256::<1>(p)),
                        );
                        (pick(w0, w1, wd.oa), pick(w0, w1, wd.ob))
                    })
                } else {
                    let (a, bb) = split_f16(_mm256_i32gather_epi32::<2>(base.cast(), b.idx));
                    let (cc, d) = split_f16(_mm256_i32gather_epi32::<2>(base.cast(), idx1));
                    bilinear(a, bb, cc, d, b.fx, b.fy)
                };
                let res = if all_inside {
                    v
                } else {
                    let own =
                        _mm256_cvtph_ps(_mm_loadu_si128(base.add(r.y * r.w + x).cast::<__m128i>()));
                    _mm256_blendv_ps(own, v, b.inside)
                };
                _mm_storeu_si128(
                    o.as_mut_ptr().add(x).cast::<__m128i>(),
                    _mm256_cvtps_ph::<_MM_FROUND_TO_NEAREST_INT>(res),
                );
            }
            count(n, b.inside);
        }
        n.warped += 8 * plains;
        end
    }

    /// # Safety
    /// AVX2, FMA and F16C; `r.simd_ok()`.
    #[target_feature(enable = "avx2,fma,f16c")]
    pub unsafe fn row_f32(
        r: &Row<'_, f32>,
        out: &mut [&mut [f32]; 3],
        n: &mut WarpCounts,
    ) -> usize {
        row_f32_with::<true>(r, out, n)
    }

    /// [`row_f32`], with the plain blocks ([`plain`]) taken or not (`PLAIN`; a test checks
    /// that both give the same bits).
    ///
    /// # Safety
    /// As [`row_f32`].
    #[target_feature(enable = "avx2,fma,f16c")]
    pub(crate) unsafe fn row_f32_with<const PLAIN: bool>(
        r: &Row<'_, f32>,
        out: &mut [&mut [f32]; 3],
        n: &mut WarpCounts,
    ) -> usize {
        let plane = r.w * r.h;
        let wv = _mm256_set1_epi32(r.w as i32);
        let one = _mm256_set1_epi32(1);
        let end = r.w / 8 * 8;
        let mut plains = 0u64;
        for x in (0..end).step_by(8) {
            if let Some(p) = PLAIN.then(|| plain(r, x)).flatten() {
                for (c, o) in out.iter_mut().enumerate() {
                    let q = r.src.as_ptr().add(c * plane + p.at);
                    let ld = |k: usize| _mm256_loadu_ps(q.add(k));
                    let v = plain_blend(&p, r.w, ld);
                    _mm256_storeu_ps(o.as_mut_ptr().add(x), v);
                }
                plains += 1;
                continue;
            }
            let b = setup(r, x);
            let win = window(&b, r.w);
            // Every sample inside (the usual case): the unwarped pixel is not needed.
            let all_inside = _mm256_movemask_ps(b.inside) == 0xFF;
            let idx1 = _mm256_add_epi32(b.idx, wv);
            for (c, o) in out.iter_mut().enumerate() {
                let base = r.src.as_ptr().add(c * plane);
                let v = if let Some(wd) = &win {
                    from_window(wd, &b, |yy| taps_f32(wd, base.add(yy * r.w + wd.x0)))
                } else {
                    let a = _mm256_i32gather_ps::<4>(base, b.idx);
                    let bb = _mm256_i32gather_ps::<4>(base, _mm256_add_epi32(b.idx, one));
                    let cc = _mm256_i32gather_ps::<4>(base, idx1);
                    let d = _mm256_i32gather_ps::<4>(base, _mm256_add_epi32(idx1, one));
                    bilinear(a, bb, cc, d, b.fx, b.fy)
                };
                let res = if all_inside {
                    v
                } else {
                    _mm256_blendv_ps(_mm256_loadu_ps(base.add(r.y * r.w + x)), v, b.inside)
                };
                _mm256_storeu_ps(o.as_mut_ptr().add(x), res);
            }
            count(n, b.inside);
        }
        n.warped += 8 * plains;
        end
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
                // SAFETY: the CPU has AVX2/FMA/F16C (checked); the rows fit (`simd_ok`).
                unsafe {
                    assert!(r32.simd_ok());
                    let [a0, a1, a2, b0, b1, b2] = &mut o32;
                    avx::row_f32_with::<true>(&r32, &mut [a0, a1, a2], &mut n);
                    avx::row_f32_with::<false>(&r32, &mut [b0, b1, b2], &mut m);
                    let [a0, a1, a2, b0, b1, b2] = &mut o16;
                    avx::row_f16_with::<true>(&r16, &mut [a0, a1, a2], &mut n);
                    avx::row_f16_with::<false>(&r16, &mut [b0, b1, b2], &mut m);
                    for x in (0..w).step_by(8) {
                        if let Some(p) = avx::plain(&r32, x) {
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
