//! AVX2 + FMA + F16C code shared by the flow module's backends: the 8-lane bilinear stencil
//! machinery (a block's stencils, the 16-column window their taps fall in, the window blend)
//! that both the warp rows ([`super::warp`]'s `avx2`) and the grid's move to an instant
//! ([`super::grid`]'s `avx2`) use, and [`luma_row`] compiled for AVX2. The run-time dispatch
//! is at each operation's portable entry in the parent modules.
//!
//! The functions here are safe `#[target_feature]` functions where their only requirement is
//! the CPU features (they can be called without `unsafe` only from code compiled with the same
//! features), and `unsafe fn` where they also read through a raw pointer.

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
    pub(crate) oa: __m256i,
    pub(crate) ob: __m256i,
    up: Option<__m256>,
    /// Lane `i`'s left tap is column `x0 + i` (`oa` is 0..8): the taps are two plain loads
    /// at `x0` and `x0 + 1`, no permutes (a smooth flow whose horizontal displacement has
    /// the same integer part across the block, the usual case).
    pub(crate) straight: bool,
}

/// The smallest and largest of eight lanes.
#[target_feature(enable = "avx2,fma,f16c")]
#[inline]
pub(crate) fn min_max(v: __m256i) -> (i32, i32) {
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
pub(crate) fn window(b: &Block, w: usize) -> Option<Window> {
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
    let up =
        (yhi > ylo).then(|| _mm256_castsi256_ps(_mm256_cmpgt_epi32(b.iy, _mm256_set1_epi32(ylo))));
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
pub(crate) fn from_window(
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
///
/// # Safety
/// The CPU must support AVX2, FMA and F16C, and `p` must be valid for reading 16 samples (a
/// window row: [`window`] keeps the window inside the image row).
#[target_feature(enable = "avx2,fma,f16c")]
#[inline]
pub(crate) unsafe fn taps_f32(wd: &Window, p: *const f32) -> (__m256, __m256) {
    if wd.straight {
        // SAFETY: the caller's contract: 16 readable samples at `p`; these loads read 0..9.
        return unsafe { (_mm256_loadu_ps(p), _mm256_loadu_ps(p.add(1))) };
    }
    // SAFETY: the caller's contract: 16 readable samples at `p`; these loads read 0..16.
    let (w0, w1) = unsafe { (_mm256_loadu_ps(p), _mm256_loadu_ps(p.add(8))) };
    (pick(w0, w1, wd.oa), pick(w0, w1, wd.ob))
}

/// Lanes `o` of the 16-sample window `w0 | w1` (`o` in 0..16).
#[target_feature(enable = "avx2,fma,f16c")]
#[inline]
pub(crate) fn pick(w0: __m256, w1: __m256, o: __m256i) -> __m256 {
    let hi = _mm256_castsi256_ps(_mm256_cmpgt_epi32(o, _mm256_set1_epi32(7)));
    _mm256_blendv_ps(
        _mm256_permutevar8x32_ps(w0, o),
        _mm256_permutevar8x32_ps(w1, o),
        hi,
    )
}

/// The bilinear blend of four taps (top left, top right, bottom left, bottom right) by the
/// fractions `fx`, `fy`, in three FMAs.
#[target_feature(enable = "avx2,fma,f16c")]
#[inline]
pub(crate) fn bilinear(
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

/// [`super::luma_row`]'s portable loop compiled for AVX2 (vectorised by the compiler: the same
/// operations, unfused, so the same bits).
#[target_feature(enable = "avx2")]
pub(crate) fn luma_row(r: &[f32], g: &[f32], b: &[f32], lum: &mut [f32]) {
    super::luma_row_portable(r, g, b, lum);
}
