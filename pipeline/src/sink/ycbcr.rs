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
            || (scratch(w), vec![0i32; 2 * w]),
            |((top, bottom, tmp), chroma), (pair, ((y, cb), cr))| {
                rgb_row(enc, img, 2 * pair, top, tmp);
                rgb_row(enc, img, 2 * pair + 1, bottom, tmp);
                let (y0, y1) = y.split_at_mut(w);
                let (pb, pr) = chroma.split_at_mut(w);
                let (pb0, pb1) = pb.split_at_mut(cw);
                let (pr0, pr1) = pr.split_at_mut(cw);
                // Each row's Y' and the sum of its pixel pairs' signed chroma, then the 2×2 sums.
                for (rgb, yrow, pb, pr) in [
                    (&*top, y0, &mut *pb0, &mut *pr0),
                    (&*bottom, y1, &mut *pb1, &mut *pr1),
                ] {
                    let (r, rest) = rgb.split_at(w);
                    let (g, b) = rest.split_at(w);
                    for cx in 0..cw {
                        let (ya, ba, ra) = ycbcr8(r[2 * cx], g[2 * cx], b[2 * cx]);
                        let (yb, bb, rb) = ycbcr8(r[2 * cx + 1], g[2 * cx + 1], b[2 * cx + 1]);
                        yrow[2 * cx] = ya;
                        yrow[2 * cx + 1] = yb;
                        pb[cx] = ba + bb;
                        pr[cx] = ra + rb;
                    }
                }
                for cx in 0..cw {
                    cb[cx] = chroma8((pb0[cx] + pb1[cx] + 2) >> 2);
                    cr[cx] = chroma8((pr0[cx] + pr1[cx] + 2) >> 2);
                }
            },
        );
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
        s.chroma.resize(4 * w, 0);
        band_420(enc, w, detail, low, s, (y, cb, cr));
    });
}

/// Per-thread scratch rows of [`encode_420_band`] (a row pair): linear R, G, B planes, their
/// 8-bit values, the luma offsets from the block means, the signed chroma.
#[derive(Default)]
struct Scratch {
    lin: Vec<f32>,
    rgb: Vec<u8>,
    off: Vec<f32>,
    chroma: Vec<i32>,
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
        // The matrix on whole rows (the arithmetic of `ycbcr8`), then the 2×2 chroma means.
        let (rr, rest) = s.rgb.split_at(n);
        let (gg, bb) = rest.split_at(n);
        let yrows = &mut y[2 * r * w..(2 * r + 2) * w];
        let (pb, pr) = s.chroma.split_at_mut(n);
        for (((((yo, pb), pr), &r), &g), &b) in yrows
            .iter_mut()
            .zip(pb.iter_mut())
            .zip(pr.iter_mut())
            .zip(rr)
            .zip(gg)
            .zip(bb)
        {
            let (r, g, b) = (i32::from(r), i32::from(g), i32::from(b));
            let yv = (54 * r + 183 * g + 19 * b + 128) >> 8;
            *pb = ((b - yv) * 138 + 128) >> 8;
            *pr = ((r - yv) * 163 + 128) >> 8;
            *yo = yv.clamp(0, 255) as u8;
        }
        let (cbr, crr) = (&mut cb[r * cw..(r + 1) * cw], &mut cr[r * cw..(r + 1) * cw]);
        for (plane, out) in [(&*pb, cbr), (&*pr, crr)] {
            let (t, u) = plane.split_at(w);
            for ((o, t), u) in out.iter_mut().zip(t.chunks_exact(2)).zip(u.chunks_exact(2)) {
                *o = chroma8((t[0] + t[1] + u[0] + u[1] + 2) >> 2);
            }
        }
    }
}
