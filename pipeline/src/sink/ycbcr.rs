//! The 8-bit sinks' one-pass encode: linear f32 frame → exposure, tone map, sRGB →
//! Y'CbCr 4:4:4 / 4:2:0 planes (Y4M) or YUYV 4:2:2 (V4L2), row by row (row pairs for 4:2:0) on
//! rayon's pool, without a full-frame 8-bit RGB intermediate. Each row's RGB lives in a
//! per-thread scratch row of `3·width` bytes (in L1), so the frame is read once and the planes
//! written once.
//!
//! The arithmetic is the sinks' own (the sRGB lookup of [`Encode8`], the fixed-point BT.709
//! full-range matrix of the Y4M sink, the float limited-range formula of the YUYV sink), so the
//! output is byte-identical to the two-pass encode it replaces; the unit tests check that. The
//! per-pixel and per-row-pair arithmetic ([`ycbcr8`], [`chroma8`], [`matrix_420`]) is
//! `relume_color`'s, shared with the 4:2:0 band encode of the detail form.

use crate::image::{Image, Layout};
use rayon::prelude::*;
use relume_color::ycbcr::{chroma8, matrix_420, ycbcr8};
use relume_color::Encode8;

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

/// The two-pass 4:2:0 encode the sinks used before the one-pass encode: a full-frame 8-bit RGB
/// buffer (`rgb`), then the matrix and the 2×2 chroma average on one thread, into `out` (Y', Cb,
/// Cr planes). Kept as the reference of the one-pass encode's byte-identity test and as the
/// same-run baseline of `benches/pipeline_e2e.rs`; the sinks use the one-pass encode.
#[doc(hidden)]
pub fn encode_420_two_pass(enc: &Encode8, img: &Image<f32>, rgb: &mut Vec<u8>, out: &mut Vec<u8>) {
    super::display::to_rgb8(enc, img, rgb);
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
                crate::sink::to_rgb8(&enc, &img, &mut rgb);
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
