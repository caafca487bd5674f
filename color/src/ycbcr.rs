//! Full-range BT.709 Y'CbCr of 8-bit sRGB, as the Y4M `C420jpeg` planes hold it: the fixed-point
//! matrix of one pixel ([`ycbcr8`], [`chroma8`]), the 4:2:0 matrix of a row pair ([`matrix_420`],
//! AVX2 where the CPU has it, checked against the portable loop), and one band of a 4:2:0 frame
//! encoded from the luma-detail form ([`encode_420_band`], what the fused relight-and-encode of
//! the numerics writes).
//!
//! The runtime's encodes of whole images (4:4:4, 4:2:0, YUYV) are built on the same functions,
//! so every path gives the same bytes.

use crate::display::Encode8;

/// Full-range BT.709 Y'CbCr of one 8-bit sRGB pixel, fixed point (within 1 code of the float
/// formula): `Y'` and the signed chroma (add 128 for the code).
#[inline]
pub fn ycbcr8(r: u8, g: u8, b: u8) -> (u8, i32, i32) {
    let (r, g, b) = (r as i32, g as i32, b as i32);
    let y = (54 * r + 183 * g + 19 * b + 128) >> 8;
    let cb = ((b - y) * 138 + 128) >> 8;
    let cr = ((r - y) * 163 + 128) >> 8;
    (y.clamp(0, 255) as u8, cb, cr)
}

/// The 8-bit code of a signed chroma value from [`ycbcr8`] (offset by 128, clamped).
#[inline]
pub fn chroma8(c: i32) -> u8 {
    (c + 128).clamp(0, 255) as u8
}

/// The full-range BT.709 4:2:0 matrix (the Y4M `C420jpeg` planes') on a row pair of 8-bit sRGB:
/// `Y'` of every pixel into `y0`/`y1`, and the rounded mean of each 2×2 block's signed chroma into `cb`/`cr`
/// (`w/2` each), with the arithmetic of [`ycbcr8`] and [`chroma8`]. AVX2 where the CPU has it
/// (detected at run time; byte-identical to the portable loop, tested exhaustively over the
/// 2×2 blocks' extremes and on random rows), 32 pixels at a time.
pub fn matrix_420(
    top: [&[u8]; 3],
    bottom: [&[u8]; 3],
    y0: &mut [u8],
    y1: &mut [u8],
    cb: &mut [u8],
    cr: &mut [u8],
) {
    let cw = cb.len();
    let mut done = 0;
    #[cfg(target_arch = "x86_64")]
    if avx::available() {
        // SAFETY: AVX2 was detected just above; `avx::matrix_420` checks every slice length.
        done = unsafe { avx::matrix_420(top, bottom, y0, y1, cb, cr) };
    }
    matrix_420_portable(top, bottom, y0, y1, cb, cr, done..cw);
}

/// [`matrix_420`] for the chroma columns `cols` (the reference of the AVX2 path).
fn matrix_420_portable(
    top: [&[u8]; 3],
    bottom: [&[u8]; 3],
    y0: &mut [u8],
    y1: &mut [u8],
    cb: &mut [u8],
    cr: &mut [u8],
    cols: std::ops::Range<usize>,
) {
    for cx in cols {
        let (mut sb, mut sr) = (0, 0);
        for (rgb, yrow) in [(top, &mut *y0), (bottom, &mut *y1)] {
            for x in [2 * cx, 2 * cx + 1] {
                let (py, pb, pr) = ycbcr8(rgb[0][x], rgb[1][x], rgb[2][x]);
                yrow[x] = py;
                sb += pb;
                sr += pr;
            }
        }
        cb[cx] = chroma8((sb + 2) >> 2);
        cr[cx] = chroma8((sr + 2) >> 2);
    }
}

#[cfg(target_arch = "x86_64")]
mod avx {
    use std::arch::x86_64::*;

    pub fn available() -> bool {
        static OK: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
        *OK.get_or_init(|| is_x86_feature_detected!("avx2"))
    }

    /// `Y'` (16 lanes of u16) and the signed chroma (16 lanes of i16) of 16 pixels at `x`.
    ///
    /// `Y' = (54 R + 183 G + 19 B + 128) >> 8` fits u16 (at most 65 408), so it is computed in
    /// 16-bit lanes. `((B − Y') · 138 + 128) >> 8` is `mulhrs(B − Y', 138 · 128)`: mulhrs gives
    /// `⌊(a·b + 2^14) / 2^15⌋` from the full product, and with `b = 128·k` that is
    /// `⌊(a·k + 128) / 2^8⌋`, the arithmetic shift of the scalar formula, exactly.
    ///
    /// # Safety
    /// The CPU must support AVX2, and each of the three rows must hold at least `x + 16` bytes
    /// (16 are loaded from `x`).
    #[inline]
    #[target_feature(enable = "avx2")]
    unsafe fn pixels16(rgb: [&[u8]; 3], x: usize) -> (__m256i, __m256i, __m256i) {
        let ld = |p: &[u8]| _mm256_cvtepu8_epi16(_mm_loadu_si128(p.as_ptr().add(x).cast()));
        let (r, g, b) = (ld(rgb[0]), ld(rgb[1]), ld(rgb[2]));
        let sum = _mm256_add_epi16(
            _mm256_add_epi16(
                _mm256_mullo_epi16(r, _mm256_set1_epi16(54)),
                _mm256_mullo_epi16(g, _mm256_set1_epi16(183)),
            ),
            _mm256_add_epi16(
                _mm256_mullo_epi16(b, _mm256_set1_epi16(19)),
                _mm256_set1_epi16(128),
            ),
        );
        let y = _mm256_srli_epi16(sum, 8);
        let cb = _mm256_mulhrs_epi16(_mm256_sub_epi16(b, y), _mm256_set1_epi16(138 * 128));
        let cr = _mm256_mulhrs_epi16(_mm256_sub_epi16(r, y), _mm256_set1_epi16(163 * 128));
        (y, cb, cr)
    }

    /// 16 chroma codes from two halves' 2×2 sums (8 lanes of i32 each): `clamp(((s + 2) >> 2)
    /// + 128, 0, 255)`, stored at `out`.
    ///
    /// # Safety
    /// The CPU must support AVX2, and `out` must be valid for writes of 16 bytes.
    #[inline]
    #[target_feature(enable = "avx2")]
    unsafe fn store_chroma(out: *mut u8, s0: __m256i, s1: __m256i) {
        let q = |s| _mm256_srai_epi32(_mm256_add_epi32(s, _mm256_set1_epi32(2)), 2);
        let c = _mm256_permute4x64_epi64(_mm256_packs_epi32(q(s0), q(s1)), 0xD8);
        let c = _mm256_add_epi16(c, _mm256_set1_epi16(128));
        let b = _mm256_permute4x64_epi64(_mm256_packus_epi16(c, c), 0xD8);
        _mm_storeu_si128(out.cast(), _mm256_castsi256_si128(b));
    }

    /// The AVX2 [`super::matrix_420`] over whole groups of 32 pixels; returns the chroma columns
    /// done (the caller finishes the rest).
    ///
    /// # Safety
    /// The CPU must support AVX2.
    #[target_feature(enable = "avx2")]
    pub unsafe fn matrix_420(
        top: [&[u8]; 3],
        bottom: [&[u8]; 3],
        y0: &mut [u8],
        y1: &mut [u8],
        cb: &mut [u8],
        cr: &mut [u8],
    ) -> usize {
        let cw = cb.len().min(cr.len());
        let w = [top[0], top[1], top[2], bottom[0], bottom[1], bottom[2]]
            .iter()
            .map(|p| p.len())
            .chain([y0.len(), y1.len()])
            .min()
            .unwrap_or(0)
            .min(2 * cw);
        let groups = w / 32;
        let ones = _mm256_set1_epi16(1);
        for gi in 0..groups {
            let x = 32 * gi;
            let mut sb = [_mm256_setzero_si256(); 2];
            let mut sr = [_mm256_setzero_si256(); 2];
            for (rgb, yrow) in [(top, &mut *y0), (bottom, &mut *y1)] {
                let (ya, ba, ra) = pixels16(rgb, x);
                let (yb, bb, rb) = pixels16(rgb, x + 16);
                let yy = _mm256_permute4x64_epi64(_mm256_packus_epi16(ya, yb), 0xD8);
                _mm256_storeu_si256(yrow.as_mut_ptr().add(x).cast(), yy);
                // Pair sums of the signed chroma (in order: madd stays within 128-bit lanes).
                sb[0] = _mm256_add_epi32(sb[0], _mm256_madd_epi16(ba, ones));
                sb[1] = _mm256_add_epi32(sb[1], _mm256_madd_epi16(bb, ones));
                sr[0] = _mm256_add_epi32(sr[0], _mm256_madd_epi16(ra, ones));
                sr[1] = _mm256_add_epi32(sr[1], _mm256_madd_epi16(rb, ones));
            }
            store_chroma(cb.as_mut_ptr().add(16 * gi), sb[0], sb[1]);
            store_chroma(cr.as_mut_ptr().add(16 * gi), sr[0], sr[1]);
        }
        16 * groups
    }
}

/// One band of a 4:2:0 frame from the luma-detail form (the reduced relight of 4:2:0 outputs):
/// `detail` is `2·rows × w` linear luma at full resolution, `low` the `rows × w/2` linear R, G, B block means
/// of the relit frame. Each pixel's linear RGB is its block's mean colour plus the pixel's luma
/// detail (`detail − block mean of detail`, the same for the three channels), which is exact where
/// the block's chroma is constant; then the display transform and the full-range BT.709 4:2:0
/// encode ([`matrix_420`], the arithmetic of the Y4M sink's 4:2:0 encode) into `y`
/// (`2·rows × w`), `cb`, `cr` (`rows × w/2`). `w` must be even.
///
/// Done a row pair at a time in passes the compiler vectorises (reconstruct the linear RGB of
/// both rows, [`Encode8::encode_slice`], the matrix), in per-thread scratch rows.
pub fn encode_420_band(
    enc: &Encode8,
    w: usize,
    detail: &[f32],
    low: [&[f32]; 3],
    y: &mut [u8],
    cb: &mut [u8],
    cr: &mut [u8],
) {
    thread_local! {
        static SCRATCH: std::cell::RefCell<Scratch> = std::cell::RefCell::new(Scratch::default());
    }
    SCRATCH.with(|s| {
        let s = &mut *s.borrow_mut();
        s.lin.resize(6 * w, 0.0);
        s.rgb.resize(6 * w, 0);
        s.off.resize(2 * w, 0.0);
        band_420(enc, w, detail, low, s, (y, cb, cr));
    });
}

/// Per-thread scratch rows of [`encode_420_band`] (a row pair): linear R, G, B planes, their
/// 8-bit values, the luma offsets from the block means.
#[derive(Default)]
struct Scratch {
    lin: Vec<f32>,
    rgb: Vec<u8>,
    off: Vec<f32>,
}

/// [`encode_420_band`] with its scratch rows.
fn band_420(
    enc: &Encode8,
    w: usize,
    detail: &[f32],
    low: [&[f32]; 3],
    s: &mut Scratch,
    (y, cb, cr): (&mut [u8], &mut [u8], &mut [u8]),
) {
    let cw = w / 2;
    let rows = cb.len() / cw.max(1);
    let n = 2 * w;
    for r in 0..rows {
        let d = &detail[2 * r * w..(2 * r + 2) * w];
        // Each pixel's luma offset from its block's mean (the detail the block means lack).
        let (o0, o1) = s.off.split_at_mut(w);
        let (d0, d1) = d.split_at(w);
        for (((o0, o1), d0), d1) in o0
            .chunks_exact_mut(2)
            .zip(o1.chunks_exact_mut(2))
            .zip(d0.chunks_exact(2))
            .zip(d1.chunks_exact(2))
        {
            let mean = 0.25 * (d0[0] + d0[1] + d1[0] + d1[1]);
            o0[0] = d0[0] - mean;
            o0[1] = d0[1] - mean;
            o1[0] = d1[0] - mean;
            o1[1] = d1[1] - mean;
        }
        // Linear R, G, B of both rows: block mean colour + offset.
        for (c, plane) in s.lin.chunks_exact_mut(n).enumerate() {
            let m = &low[c][r * cw..(r + 1) * cw];
            for (row, off) in plane.chunks_exact_mut(w).zip(s.off.chunks_exact(w)) {
                for ((px, o), &mc) in row.chunks_exact_mut(2).zip(off.chunks_exact(2)).zip(m) {
                    px[0] = mc + o[0];
                    px[1] = mc + o[1];
                }
            }
        }
        enc.encode_slice(&s.lin, &mut s.rgb);
        // The matrix and the 2×2 chroma means (the arithmetic of `ycbcr8`).
        let (rr, rest) = s.rgb.split_at(n);
        let (gg, bb) = rest.split_at(n);
        let (y0, y1) = y[2 * r * w..(2 * r + 2) * w].split_at_mut(w);
        matrix_420(
            [&rr[..w], &gg[..w], &bb[..w]],
            [&rr[w..], &gg[w..], &bb[w..]],
            y0,
            y1,
            &mut cb[r * cw..(r + 1) * cw],
            &mut cr[r * cw..(r + 1) * cw],
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The dispatched 4:2:0 matrix (AVX2 here when the CPU has it) against the portable loop,
    /// byte for byte: every pixel of every row at each of the values where the fixed-point
    /// formulas round or clamp differently (0, 1, 127, 128, 254, 255 and neighbours) in a sweep
    /// that puts each value at every position of a 2×2 block, then random rows of widths that
    /// leave tails of every length after the 32-pixel groups.
    #[test]
    fn the_simd_matrix_is_byte_identical_to_the_portable_matrix() {
        fn check(rows: &[Vec<u8>; 6], w: usize) {
            let top = [&rows[0][..w], &rows[1][..w], &rows[2][..w]];
            let bot = [&rows[3][..w], &rows[4][..w], &rows[5][..w]];
            let cw = w / 2;
            let (mut ya, mut ca, mut cra) = (vec![0; 2 * w], vec![0; cw], vec![0; cw]);
            let (mut yc, mut cc, mut crc) = (vec![0; 2 * w], vec![0; cw], vec![0; cw]);
            let (y0, y1) = ya.split_at_mut(w);
            matrix_420(top, bot, y0, y1, &mut ca, &mut cra);
            let (y2, y3) = yc.split_at_mut(w);
            matrix_420_portable(top, bot, y2, y3, &mut cc, &mut crc, 0..cw);
            assert_eq!(ya, yc, "Y' at width {w}");
            assert_eq!((ca, cra), (cc, crc), "chroma at width {w}");
        }
        let special: Vec<u8> = vec![0, 1, 2, 63, 64, 126, 127, 128, 129, 191, 192, 253, 254, 255];
        let n = special.len();
        // Each channel of each of the four block positions cycles through the values at its own
        // stride, so every combination of one channel's value with another's appears.
        let w = 2 * n * n * n;
        let rows: [Vec<u8>; 6] = std::array::from_fn(|k| {
            let stride = [1, n, n * n][k % 3];
            (0..w)
                .map(|x| special[(x / 2 / stride + k / 3 + x % 2) % n])
                .collect()
        });
        check(&rows, w);
        let mut state = 0x9E37_79B9_7F4A_7C15u64;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 24) as u8
        };
        for w in (2..=130).step_by(2) {
            let rows: [Vec<u8>; 6] = std::array::from_fn(|_| (0..w).map(|_| next()).collect());
            check(&rows, w);
        }
    }
}
