//! The AVX2 + FMA + F16C backend of the warp ([`super::warp_planar`]): one output row, 8 pixels
//! at a time. Where the eight stencils' top rows are one row or two neighbours and their
//! columns lie within a 16-sample window (a smooth flow), the taps are permuted out of two
//! window loads per channel and window row (two rows, or three); elsewhere they are gathered
//! (f16: one 32-bit gather fetches a tap and its right neighbour). FMA blends; the unwarped
//! pixel is blended in where the sample falls outside. [`super::Texel::row_simd`] chooses this
//! path at run time; the portable row in the parent module is the reference it is tested
//! against, and finishes each row past the last whole block.
//!
//! Bounds, for the `unsafe` blocks below: a row's caller guarantees `r.simd_ok()` (`w, h ≥ 2`,
//! `3 w h` source samples, `w` displacements of each kind) and output rows of `w` samples;
//! blocks start at `x`, a multiple of 8 with `x + 8 ≤ w`.

use super::{Row, WarpCounts};
use crate::flow::avx2::{bilinear, from_window, min_max, pick, taps_f32, window, Block};
use half::f16;
use std::arch::x86_64::*;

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
///
/// # Safety
/// The CPU must support AVX2, FMA and F16C, and `r.du` and `r.dv` must hold at least `x + 8`
/// samples.
#[target_feature(enable = "avx2,fma,f16c")]
#[inline]
pub(crate) unsafe fn plain<T>(r: &Row<'_, T>, x: usize) -> Option<Plain> {
    let lanes = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
    let sx = _mm256_add_ps(
        _mm256_add_ps(_mm256_set1_ps(x as f32), _mm256_cvtepi32_ps(lanes)),
        // SAFETY: the caller's contract: `r.du` holds `x + 8` samples.
        unsafe { _mm256_loadu_ps(r.du.as_ptr().add(x)) },
    );
    let sy = _mm256_add_ps(
        _mm256_set1_ps(r.y as f32),
        // SAFETY: the caller's contract: `r.dv` holds `x + 8` samples.
        unsafe { _mm256_loadu_ps(r.dv.as_ptr().add(x)) },
    );
    let (x0, y0) = (_mm256_floor_ps(sx), _mm256_floor_ps(sy));
    let (ix, iy) = (_mm256_cvtps_epi32(x0), _mm256_cvtps_epi32(y0));
    // Lane i's column less i: one value (no step) or two neighbours (one step).
    let k = _mm256_sub_epi32(ix, lanes);
    let (k0, iy0) = (_mm256_cvtsi256_si32(k), _mm256_cvtsi256_si32(iy));
    if _mm256_movemask_epi8(_mm256_cmpeq_epi32(iy, _mm256_set1_epi32(iy0))) != -1 {
        return None;
    }
    let (lo, step) = if _mm256_movemask_epi8(_mm256_cmpeq_epi32(k, _mm256_set1_epi32(k0))) == -1 {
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
pub(crate) fn plain_blend(p: &Plain, w: usize, ld: impl Fn(usize) -> __m256) -> __m256 {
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
///
/// # Safety
/// The CPU must support AVX2, FMA and F16C, and `r.du` and `r.dv` must hold at least `x + 8`
/// samples.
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
        // SAFETY: the caller's contract: `r.du` holds `x + 8` samples.
        unsafe { _mm256_loadu_ps(r.du.as_ptr().add(x)) },
    );
    let sy = _mm256_add_ps(
        _mm256_set1_ps(r.y as f32),
        // SAFETY: the caller's contract: `r.dv` holds `x + 8` samples.
        unsafe { _mm256_loadu_ps(r.dv.as_ptr().add(x)) },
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

/// The two f16 taps packed in each 32-bit lane, as f32 (left, right).
#[target_feature(enable = "avx2,fma,f16c")]
#[inline]
fn split_f16(g: __m256i) -> (__m256, __m256) {
    let lo = _mm256_and_si256(g, _mm256_set1_epi32(0xFFFF));
    let hi = _mm256_srli_epi32::<16>(g);
    // Per 128-bit lane: lo 0-3, hi 0-3 | lo 4-7, hi 4-7; then qwords 0, 2, 1, 3.
    let p = _mm256_permute4x64_epi64::<0b11_01_10_00>(_mm256_packus_epi32(lo, hi));
    (
        _mm256_cvtph_ps(_mm256_castsi256_si128(p)),
        _mm256_cvtph_ps(_mm256_extracti128_si256::<1>(p)),
    )
}

/// Counts a gathered block's pixels: those inside the image are warped, the others border.
#[target_feature(enable = "avx2,fma,f16c")]
#[inline]
fn count(n: &mut WarpCounts, inside: __m256) {
    let k = u64::from(_mm256_movemask_ps(inside).count_ones());
    n.warped += k;
    n.border += 8 - k;
}

/// The AVX2 part of one f16 output row: writes pixels `0..k` of each channel's row and returns
/// `k`, the row's whole blocks of 8.
///
/// # Safety
/// The CPU must support AVX2, FMA and F16C; `r.simd_ok()`, and each `out` row holds at least
/// `r.w` samples.
#[target_feature(enable = "avx2,fma,f16c")]
pub(crate) unsafe fn row_f16(
    r: &Row<'_, f16>,
    out: &mut [&mut [f16]; 3],
    n: &mut WarpCounts,
) -> usize {
    // SAFETY: this function's contract is `row_f16_with`'s.
    unsafe { row_f16_with::<true>(r, out, n) }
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
        // SAFETY: `x + 8 <= end <= r.w`, and `r.du`, `r.dv` hold `r.w` (`r.simd_ok()`).
        if let Some(p) = PLAIN.then(|| unsafe { plain(r, x) }).flatten() {
            for (c, o) in out.iter_mut().enumerate() {
                // SAFETY: `plain` checked that every load `plain_blend` asks of `ld` lies in
                // channel `c`'s plane of `r.src`; the store is pixels `x..x + 8` of `o`.
                unsafe {
                    let q = r.src.as_ptr().add(c * plane + p.at).cast::<u16>();
                    let ld = |k: usize| _mm256_cvtph_ps(_mm_loadu_si128(q.add(k).cast()));
                    let v = plain_blend(&p, r.w, ld);
                    _mm_storeu_si128(
                        o.as_mut_ptr().add(x).cast::<__m128i>(),
                        _mm256_cvtps_ph::<_MM_FROUND_TO_NEAREST_INT>(v),
                    );
                }
            }
            plains += 1;
            continue;
        }
        // SAFETY: as for `plain` above.
        let b = unsafe { setup(r, x) };
        let win = window(&b, r.w);
        // Every sample inside (the usual case): the unwarped pixel is not needed.
        let all_inside = _mm256_movemask_ps(b.inside) == 0xFF;
        let idx1 = _mm256_add_epi32(b.idx, wv);
        for (c, o) in out.iter_mut().enumerate() {
            // SAFETY: the window (`window`: 16 columns inside the row, rows inside the image),
            // the gathered taps (clamped by `setup`) and pixels `x..x + 8` lie in channel `c`'s
            // plane of `r.src` (`r.simd_ok()`); the store is pixels `x..x + 8` of `o`.
            unsafe {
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
        }
        count(n, b.inside);
    }
    n.warped += 8 * plains;
    end
}

/// The AVX2 part of one f32 output row: writes pixels `0..k` of each channel's row and returns
/// `k`, the row's whole blocks of 8.
///
/// # Safety
/// The CPU must support AVX2, FMA and F16C; `r.simd_ok()`, and each `out` row holds at least
/// `r.w` samples.
#[target_feature(enable = "avx2,fma,f16c")]
pub(crate) unsafe fn row_f32(
    r: &Row<'_, f32>,
    out: &mut [&mut [f32]; 3],
    n: &mut WarpCounts,
) -> usize {
    // SAFETY: this function's contract is `row_f32_with`'s.
    unsafe { row_f32_with::<true>(r, out, n) }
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
        // SAFETY: `x + 8 <= end <= r.w`, and `r.du`, `r.dv` hold `r.w` (`r.simd_ok()`).
        if let Some(p) = PLAIN.then(|| unsafe { plain(r, x) }).flatten() {
            for (c, o) in out.iter_mut().enumerate() {
                // SAFETY: `plain` checked that every load `plain_blend` asks of `ld` lies in
                // channel `c`'s plane of `r.src`; the store is pixels `x..x + 8` of `o`.
                unsafe {
                    let q = r.src.as_ptr().add(c * plane + p.at);
                    let ld = |k: usize| _mm256_loadu_ps(q.add(k));
                    let v = plain_blend(&p, r.w, ld);
                    _mm256_storeu_ps(o.as_mut_ptr().add(x), v);
                }
            }
            plains += 1;
            continue;
        }
        // SAFETY: as for `plain` above.
        let b = unsafe { setup(r, x) };
        let win = window(&b, r.w);
        // Every sample inside (the usual case): the unwarped pixel is not needed.
        let all_inside = _mm256_movemask_ps(b.inside) == 0xFF;
        let idx1 = _mm256_add_epi32(b.idx, wv);
        for (c, o) in out.iter_mut().enumerate() {
            // SAFETY: the window (`window`: 16 columns inside the row, rows inside the image),
            // the gathered taps (clamped by `setup`) and pixels `x..x + 8` lie in channel `c`'s
            // plane of `r.src` (`r.simd_ok()`); the store is pixels `x..x + 8` of `o`.
            unsafe {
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
        }
        count(n, b.inside);
    }
    n.warped += 8 * plains;
    end
}
