//! The AVX2 + FMA + F16C backend of the flow grid ([`super::FlowGrid`]): the upsample of a grid
//! row at 2, 4 or 8 pixel columns per grid column ([`upsample`]), the vertical blend of two
//! upsampled rows compiled for AVX2 ([`blend_rows`]), and the move to an instant, eight grid
//! points at a time ([`row`]). The run-time choice is in the parent module (`upsample_row`,
//! `blend_rows`, `simd_row`), whose portable paths are the reference these are tested against.

use crate::flow::avx2::{from_window, taps_f32, window, Block};
use std::arch::x86_64::*;

/// `super::blend_rows`' portable loop compiled for AVX2 (vectorised by the compiler: the same
/// operations, unfused, so the same bits).
#[target_feature(enable = "avx2")]
pub(super) fn blend_rows(out: &mut [f32], a: &[f32], b: &[f32], fy: f32, tau: f32) {
    super::blend_rows_portable(out, a, b, fy, tau);
}

/// The AVX2 blocks of `super::upsample_row`: writes `out[start..end]` (whole blocks of 8 where
/// the map's pattern holds and the load stays inside `vb`) and returns `(start, end)`; `(0, 0)`
/// for other ratios, or when `out` does not hold `ratio` samples per sample of `vb`. It checks
/// its own bounds, so it needs only the CPU features.
///
/// With pixel centres aligned, pixel `x = 8m + k` sits at grid position `(x + ½)/r − ½`: for
/// `r = 4` that is `2m − 1 + (0.625, 0.875, 1.125, 1.375, 1.625, 1.875, 2.125, 2.375)`, for
/// `r = 2` `4m − 1 + (0.75, 1.25, …, 4.25)`, for `r = 8` `m − 1 + (0.5625, 0.6875, …,
/// 1.4375)`; the integer parts index the load at `2m − 1` (`4m − 1`, `m − 1`), the fractions
/// are exact in f32.
#[target_feature(enable = "avx2,fma,f16c")]
pub(super) fn upsample(vb: &[f32], ratio: usize, out: &mut [f32]) -> (usize, usize) {
    let gw = vb.len();
    let (per, idx, fx) = match ratio {
        4 => (
            2usize,
            [0, 0, 1, 1, 1, 1, 2, 2],
            [0.625f32, 0.875, 0.125, 0.375, 0.625, 0.875, 0.125, 0.375],
        ),
        2 => (
            4,
            [0, 1, 1, 2, 2, 3, 3, 4],
            [0.75, 0.25, 0.75, 0.25, 0.75, 0.25, 0.75, 0.25],
        ),
        8 => (
            1,
            [0, 0, 0, 0, 1, 1, 1, 1],
            [
                0.5625, 0.6875, 0.8125, 0.9375, 0.0625, 0.1875, 0.3125, 0.4375,
            ],
        ),
        _ => return (0, 0),
    };
    if out.len() != ratio * gw {
        return (0, 0);
    }
    // SAFETY: `idx` holds 8 lanes of 32 bits.
    let ia = unsafe { _mm256_loadu_si256(idx.as_ptr().cast()) };
    let ib = _mm256_add_epi32(ia, _mm256_set1_epi32(1));
    // SAFETY: `fx` holds 8 lanes.
    let f = unsafe { _mm256_loadu_ps(fx.as_ptr()) };
    // Block m loads vb[per·m − 1 .. per·m + 7): m ≥ 1 and per·m + 7 ≤ gw; then every tap is
    // at most column gw − 2 (no clamp in the map) and the block ends inside `out`.
    let last = gw.saturating_sub(7) / per;
    if last < 1 {
        return (0, 0);
    }
    for m in 1..=last {
        // SAFETY: `1 <= m <= last`: the load reads `vb[per·m − 1 .. per·m + 7]`, inside `vb`
        // (`per·m + 7 <= gw`); the store writes `out[8m .. 8m + 8]`, inside `out`
        // (`8 (last + 1) <= ratio · gw = out.len()`, checked above, as `ratio · per = 8`).
        unsafe {
            let v = _mm256_loadu_ps(vb.as_ptr().add(per * m - 1));
            let a = _mm256_permutevar8x32_ps(v, ia);
            let b = _mm256_permutevar8x32_ps(v, ib);
            let r = _mm256_add_ps(a, _mm256_mul_ps(f, _mm256_sub_ps(b, a)));
            _mm256_storeu_ps(out.as_mut_ptr().add(8 * m), r);
        }
    }
    (8, 8 * (last + 1))
}

/// The AVX2 part of one row of [`FlowGrid::at_instant`](super::FlowGrid::at_instant), eight
/// grid points at a time: the three fixed-point steps, each a bilinear sample of both planes
/// (window loads where the samples lie close together, else gathers). Writes grid points `0..k`
/// of `ru`, `rv` and returns `k`, the row's whole blocks of 8.
///
/// # Safety
/// The CPU must support AVX2, FMA and F16C; `gw, gh >= 2`; `u`, `v` hold `gw × gh` samples,
/// fewer than `i32::MAX`; `ru`, `rv` hold at least `gw`.
#[target_feature(enable = "avx2,fma,f16c")]
pub unsafe fn row(
    u: &[f32],
    v: &[f32],
    [gw, gh, j]: [usize; 3],
    [sigma, sx, sy]: [f32; 3],
    ru: &mut [f32],
    rv: &mut [f32],
) -> usize {
    let end = gw / 8 * 8;
    let zero = _mm256_setzero_ps();
    let (gxmax, gymax) = (
        _mm256_set1_ps((gw - 1) as f32),
        _mm256_set1_ps((gh - 1) as f32),
    );
    let (ilim, jlim) = (
        _mm256_set1_ps((gw - 2) as f32),
        _mm256_set1_ps((gh - 2) as f32),
    );
    let (gwv, one) = (_mm256_set1_epi32(gw as i32), _mm256_set1_epi32(1));
    let (sg, vsx, vsy) = (
        _mm256_set1_ps(sigma),
        _mm256_set1_ps(sx),
        _mm256_set1_ps(sy),
    );
    let jf = _mm256_set1_ps(j as f32);
    let lane = _mm256_setr_ps(0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0);
    for i in (0..end).step_by(8) {
        // SAFETY: `i + 8 <= end <= gw`, and `ru`, `rv` hold `gw`; the window rows (`window`) and
        // the gathered taps (top left clamped to column `gw − 2`, row `gh − 2`) lie inside `u`
        // and `v`, `gw × gh` each, with indices below `i32::MAX` (all the caller's contract).
        unsafe {
            let iv = _mm256_add_ps(_mm256_set1_ps(i as f32), lane);
            let mut uu = _mm256_loadu_ps(ru.as_ptr().add(i));
            let mut vv = _mm256_loadu_ps(rv.as_ptr().add(i));
            for _ in 0..3 {
                let gx = _mm256_sub_ps(iv, _mm256_mul_ps(_mm256_mul_ps(sg, uu), vsx));
                let gy = _mm256_sub_ps(jf, _mm256_mul_ps(_mm256_mul_ps(sg, vv), vsy));
                // max(NaN, 0) is 0 (the second operand).
                let gx = _mm256_min_ps(_mm256_max_ps(gx, zero), gxmax);
                let gy = _mm256_min_ps(_mm256_max_ps(gy, zero), gymax);
                let i0 = _mm256_min_ps(_mm256_floor_ps(gx), ilim);
                let j0 = _mm256_min_ps(_mm256_floor_ps(gy), jlim);
                let (fx, fy) = (_mm256_sub_ps(gx, i0), _mm256_sub_ps(gy, j0));
                let a = _mm256_add_epi32(
                    _mm256_mullo_epi32(_mm256_cvtps_epi32(j0), gwv),
                    _mm256_cvtps_epi32(i0),
                );
                // A smooth field's samples lie within a 16-column window over two or three grid
                // rows: the taps come from window loads and permutes (the warp's window, with
                // its arithmetic, so the same values), else from gathers.
                let blk = Block {
                    ix: _mm256_cvtps_epi32(i0),
                    iy: _mm256_cvtps_epi32(j0),
                    idx: a,
                    fx,
                    fy,
                    inside: _mm256_setzero_ps(),
                };
                if let Some(wd) = window(&blk, gw) {
                    let taps = |p: *const f32| {
                        from_window(&wd, &blk, |yy| taps_f32(&wd, p.add(yy * gw + wd.x0)))
                    };
                    uu = taps(u.as_ptr());
                    vv = taps(v.as_ptr());
                    continue;
                }
                let (b, c) = (_mm256_add_epi32(a, one), _mm256_add_epi32(a, gwv));
                let d = _mm256_add_epi32(c, one);
                let lerp = |p: *const f32| {
                    let (pa, pb) = (
                        _mm256_i32gather_ps::<4>(p, a),
                        _mm256_i32gather_ps::<4>(p, b),
                    );
                    let (pc, pd) = (
                        _mm256_i32gather_ps::<4>(p, c),
                        _mm256_i32gather_ps::<4>(p, d),
                    );
                    let top = _mm256_fmadd_ps(fx, _mm256_sub_ps(pb, pa), pa);
                    let bot = _mm256_fmadd_ps(fx, _mm256_sub_ps(pd, pc), pc);
                    _mm256_fmadd_ps(fy, _mm256_sub_ps(bot, top), top)
                };
                uu = lerp(u.as_ptr());
                vv = lerp(v.as_ptr());
            }
            _mm256_storeu_ps(ru.as_mut_ptr().add(i), uu);
            _mm256_storeu_ps(rv.as_mut_ptr().add(i), vv);
        }
    }
    end
}
