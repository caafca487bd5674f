//! The 8-bit sinks' one-pass encode (issue 15): linear f32 frame → exposure, tone map, sRGB →
//! Y'CbCr 4:4:4 / 4:2:0 planes (Y4M) or YUYV 4:2:2 (V4L2), row by row (row pairs for 4:2:0) on
//! rayon's pool, without a full-frame 8-bit RGB intermediate. Each row's RGB lives in a
//! per-thread scratch row of `3·width` bytes (in L1), so the frame is read once and the planes
//! written once.
//!
//! The arithmetic is the sinks' own (the sRGB lookup of [`Encode8`], the fixed-point BT.709
//! full-range matrix of the Y4M sink, the float limited-range formula of the YUYV sink), so the
//! output is byte-identical to the two-pass encode it replaces; the unit tests check that.

use super::display::Encode8;
use crate::image::{Image, Layout};
use rayon::prelude::*;

/// Full-range BT.709 Y'CbCr of one 8-bit sRGB pixel, fixed point (within 1 code of the float
/// formula): `Y'` and the signed chroma (add 128 for the code).
#[inline]
pub(super) fn ycbcr8(r: u8, g: u8, b: u8) -> (u8, i32, i32) {
    let (r, g, b) = (r as i32, g as i32, b as i32);
    let y = (54 * r + 183 * g + 19 * b + 128) >> 8;
    let cb = ((b - y) * 138 + 128) >> 8;
    let cr = ((r - y) * 163 + 128) >> 8;
    (y.clamp(0, 255) as u8, cb, cr)
}

#[inline]
pub(super) fn chroma8(c: i32) -> u8 {
    (c + 128).clamp(0, 255) as u8
}

/// 8-bit sRGB of row `y` of `img` as three planar rows in `rgb` (`3·width`: R, then G, then B),
/// through the SIMD [`Encode8::encode_slice`]; `tmp` is scratch for an interleaved image.
fn rgb_row(enc: &Encode8, img: &Image<f32>, y: usize, rgb: &mut [u8], tmp: &mut Vec<u8>) {
    let w = img.width();
    let d = img.data();
    let (r, rest) = rgb.split_at_mut(w);
    let (g, b) = rest.split_at_mut(w);
    match img.layout() {
        Layout::Interleaved => {
            tmp.resize(3 * w, 0);
            enc.encode_slice(&d[3 * w * y..3 * w * (y + 1)], tmp);
            for (((px, r), g), b) in tmp.chunks_exact(3).zip(r).zip(g).zip(b) {
                *r = px[0];
                *g = px[1];
                *b = px[2];
            }
        }
        Layout::Planar => {
            let n = img.pixels();
            enc.encode_slice(&d[w * y..w * (y + 1)], r);
            enc.encode_slice(&d[n + w * y..n + w * (y + 1)], g);
            enc.encode_slice(&d[2 * n + w * y..2 * n + w * (y + 1)], b);
        }
    }
}

/// Per-thread scratch of the row-parallel encodes: two planar RGB rows and an interleaved one.
fn scratch(w: usize) -> (Vec<u8>, Vec<u8>, Vec<u8>) {
    (vec![0u8; 3 * w], vec![0u8; 3 * w], Vec::new())
}

/// Full-range BT.709 Y'CbCr 4:4:4 planes (`Y`, `Cb`, `Cr`, each `w·h`) into `out`.
pub(super) fn planes_444(enc: &Encode8, img: &Image<f32>, out: &mut Vec<u8>) {
    let (w, h) = (img.width(), img.height());
    out.resize(3 * w * h, 0);
    let (yp, rest) = out.split_at_mut(w * h);
    let (cbp, crp) = rest.split_at_mut(w * h);
    yp.par_chunks_mut(w)
        .zip(cbp.par_chunks_mut(w))
        .zip(crp.par_chunks_mut(w))
        .enumerate()
        .for_each_init(
            || scratch(w),
            |(rgb, _, tmp), (row, ((y, cb), cr))| {
                rgb_row(enc, img, row, rgb, tmp);
                let (r, rest) = rgb.split_at(w);
                let (g, b) = rest.split_at(w);
                for i in 0..w {
                    let (py, pb, pr) = ycbcr8(r[i], g[i], b[i]);
                    y[i] = py;
                    cb[i] = chroma8(pb);
                    cr[i] = chroma8(pr);
                }
            },
        );
}

/// Full-range BT.709 Y'CbCr 4:2:0 planes (`Y` `w·h`, then `Cb`, `Cr` each `w/2·h/2`, chroma the
/// rounded mean of each 2×2 block) into `out`. Width and height must be even.
pub(super) fn planes_420(enc: &Encode8, img: &Image<f32>, out: &mut Vec<u8>) {
    let (w, h) = (img.width(), img.height());
    let (cw, ch) = (w / 2, h / 2);
    out.resize(w * h + 2 * cw * ch, 0);
    let (yp, rest) = out.split_at_mut(w * h);
    let (cbp, crp) = rest.split_at_mut(cw * ch);
    yp.par_chunks_mut(2 * w)
        .zip(cbp.par_chunks_mut(cw))
        .zip(crp.par_chunks_mut(cw))
        .enumerate()
        .for_each_init(
            || scratch(w),
            |(top, bottom, tmp), (pair, ((y, cb), cr))| {
                rgb_row(enc, img, 2 * pair, top, tmp);
                rgb_row(enc, img, 2 * pair + 1, bottom, tmp);
                let (y0, y1) = y.split_at_mut(w);
                matrix_420(planes(top, w), planes(bottom, w), y0, y1, cb, cr);
            },
        );
}

/// The three planar rows (R, G, B, `w` each) of a `3·w` scratch row.
fn planes(rgb: &[u8], w: usize) -> [&[u8]; 3] {
    [&rgb[..w], &rgb[w..2 * w], &rgb[2 * w..3 * w]]
}

/// The Y4M sink's full-range BT.709 4:2:0 matrix on a row pair of 8-bit sRGB: `Y'` of every
/// pixel into `y0`/`y1`, and the rounded mean of each 2×2 block's signed chroma into `cb`/`cr`
/// (`w/2` each), with the arithmetic of [`ycbcr8`] and [`chroma8`]. AVX2 where the CPU has it
/// (detected at run time; byte-identical to the portable loop, tested exhaustively over the
/// 2×2 blocks' extremes and on random rows), 32 pixels at a time.
pub(super) fn matrix_420(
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

/// BT.709 limited-range YUYV (chroma averaged over each pixel pair) of the display-encoded frame
/// into `out` (`2·w·h` bytes). The width must be even.
#[cfg_attr(not(feature = "v4l2"), allow(dead_code))]
pub(super) fn yuyv(enc: &Encode8, img: &Image<f32>, out: &mut Vec<u8>) {
    let (w, h) = (img.width(), img.height());
    out.resize(2 * w * h, 0);
    out.par_chunks_mut(2 * w).enumerate().for_each_init(
        || scratch(w),
        |(rgb, _, tmp), (row, o)| {
            rgb_row(enc, img, row, rgb, tmp);
            let (r, rest) = rgb.split_at(w);
            let (g, b) = rest.split_at(w);
            for (x, q) in o.chunks_exact_mut(4).enumerate() {
                let (i, j) = (2 * x, 2 * x + 1);
                q.copy_from_slice(&super::display::yuyv_pair(&[
                    r[i], g[i], b[i], r[j], g[j], b[j],
                ]));
            }
        },
    );
}

/// The two-pass 4:2:0 encode the sinks used before issue 15: a full-frame 8-bit RGB buffer
/// (`rgb`), then the matrix and the 2×2 chroma average on one thread, into `out` (Y', Cb, Cr
/// planes). Kept as the reference of the one-pass encode's byte-identity test and as the
/// same-run baseline of `benches/pipeline_e2e.rs`; the sinks use [`encode_420_band`].
#[doc(hidden)]
pub fn encode_420_two_pass(enc: &Encode8, img: &Image<f32>, rgb: &mut Vec<u8>, out: &mut Vec<u8>) {
    enc.to_rgb8(img, rgb);
    let (w, h) = (img.width(), img.height());
    let px = |i: usize| ycbcr8(rgb[3 * i], rgb[3 * i + 1], rgb[3 * i + 2]);
    out.clear();
    out.extend((0..w * h).map(|i| px(i).0));
    let (mut cbs, mut crs) = (Vec::new(), Vec::new());
    for cy in 0..h / 2 {
        for cx in 0..w / 2 {
            let (mut cb, mut cr) = (0, 0);
            for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                let (_, b, r) = px((2 * cy + dy) * w + 2 * cx + dx);
                cb += b;
                cr += r;
            }
            cbs.push(chroma8((cb + 2) >> 2));
            crs.push(chroma8((cr + 2) >> 2));
        }
    }
    out.extend(cbs);
    out.extend(crs);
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
    use crate::sink::Display8;

    fn frame(w: usize, h: usize, layout: Layout) -> Image<f32> {
        let mut img = Image::new(w, h, layout);
        for y in 0..h {
            for x in 0..w {
                let t = (x * 7 + y * 13) as f32;
                img.set(
                    x,
                    y,
                    [
                        (t * 0.011).sin().abs() * 1.3,
                        (t * 0.003) % 1.1,
                        0.02 * (x % 50) as f32,
                    ],
                );
            }
        }
        img
    }

    #[test]
    fn one_pass_encodes_are_byte_identical_to_the_two_pass_encodes() {
        for tonemap in [crate::sink::ToneMap::Clamp, crate::sink::ToneMap::Reinhard] {
            let enc = Encode8::new(Display8 {
                tonemap,
                exposure: 0.5,
            });
            for layout in [Layout::Planar, Layout::Interleaved] {
                let img = frame(38, 12, layout);
                let mut rgb = Vec::new();
                enc.to_rgb8(&img, &mut rgb);
                let mut got = Vec::new();
                planes_420(&enc, &img, &mut got);
                assert_eq!(
                    got,
                    {
                        let (mut rgb, mut want) = (Vec::new(), Vec::new());
                        encode_420_two_pass(&enc, &img, &mut rgb, &mut want);
                        want
                    },
                    "4:2:0 {layout:?}"
                );
                planes_444(&enc, &img, &mut got);
                let want: Vec<u8> = (0..3)
                    .flat_map(|c| {
                        rgb.chunks_exact(3).map(move |p| {
                            let (y, b, r) = ycbcr8(p[0], p[1], p[2]);
                            [y, chroma8(b), chroma8(r)][c]
                        })
                    })
                    .collect();
                assert_eq!(got, want, "4:4:4 {layout:?}");
                let mut want = Vec::new();
                crate::sink::rgb8_to_yuyv(&rgb, &mut want);
                yuyv(&enc, &img, &mut got);
                assert_eq!(got, want, "YUYV {layout:?}");
            }
        }
    }
}

/// One band of a 4:2:0 frame from the luma-detail form (issue 15's reduced relight): `detail` is
/// `2·rows × w` linear luma at full resolution, `low` the `rows × w/2` linear R, G, B block means
/// of the relit frame. Each pixel's linear RGB is its block's mean colour plus the pixel's luma
/// detail (`detail − block mean of detail`, the same for the three channels), which is exact where
/// the block's chroma is constant; then the display transform and the Y4M sink's full-range
/// BT.709 4:2:0 encode (the same arithmetic as [`planes_420`]) into `y` (`2·rows × w`), `cb`, `cr`
/// (`rows × w/2`). `w` must be even.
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
