//! The 8-bit sinks' display transform on the runtime's images: [`to_rgb8`] (the PNG sink's
//! interleaved sRGB) and the V4L2 sink's YUYV ([`rgb8_to_yuyv`]). The transform itself (exposure,
//! [`ToneMap`](super::ToneMap), the sRGB code table of [`Encode8`]) is `relume_color`'s, shared with the fused
//! relight-and-encode of the numerics; a tone map that does not parse becomes a
//! [`SinkError::InvalidOption`] here.

use super::SinkError;
use crate::image::{Image, Layout};
use relume_color::{Encode8, UnknownToneMap};

/// An unknown tone map name as the sinks report it (option `tonemap`, the allowed names).
impl From<UnknownToneMap> for SinkError {
    fn from(e: UnknownToneMap) -> Self {
        SinkError::InvalidOption {
            option: "tonemap".into(),
            value: e.value,
            expected: "`clamp` or `reinhard`".into(),
        }
    }
}

/// Interleaved 8-bit sRGB of an image through `enc` (`out` is cleared first).
pub fn to_rgb8(enc: &Encode8, img: &Image<f32>, out: &mut Vec<u8>) {
    let (w, h) = (img.width(), img.height());
    out.clear();
    out.reserve(w * h * 3);
    match img.layout() {
        Layout::Interleaved => out.extend(img.data().iter().map(|&v| enc.encode(v))),
        Layout::Planar => {
            let n = w * h;
            let d = img.data();
            let (r, rest) = d.split_at(n);
            let (g, b) = rest.split_at(n);
            for ((&r, &g), &b) in r.iter().zip(g).zip(b) {
                out.extend_from_slice(&[enc.encode(r), enc.encode(g), enc.encode(b)]);
            }
        }
    }
}

/// BT.709 full-range Y'CbCr of sRGB-encoded values in [0, 1] .
fn ycbcr(r: f32, g: f32, b: f32) -> (f32, f32, f32) {
    let y = 0.2126 * r + 0.7152 * g + 0.0722 * b;
    let cb = (b - y) / 1.8556 + 0.5;
    let cr = (r - y) / 1.5748 + 0.5;
    (y, cb, cr)
}

/// One YUYV macropixel (BT.709, limited range, chroma averaged over the pair) of two 8-bit sRGB
/// pixels `px = [r0, g0, b0, r1, g1, b1]`.
#[inline]
pub(super) fn yuyv_pair(px: &[u8]) -> [u8; 4] {
    let lim = |y: f32, c: bool| -> u8 {
        if c {
            (16.0 + 224.0 * y + 0.5).clamp(0.0, 255.0) as u8
        } else {
            (16.0 + 219.0 * y + 0.5).clamp(0.0, 255.0) as u8
        }
    };
    let a = ycbcr(
        px[0] as f32 / 255.0,
        px[1] as f32 / 255.0,
        px[2] as f32 / 255.0,
    );
    let b = ycbcr(
        px[3] as f32 / 255.0,
        px[4] as f32 / 255.0,
        px[5] as f32 / 255.0,
    );
    [
        lim(a.0, false),
        lim(0.5 * (a.1 + b.1), true),
        lim(b.0, false),
        lim(0.5 * (a.2 + b.2), true),
    ]
}

/// 8-bit sRGB (interleaved) → YUYV as the V4L2 loopback sink writes it (BT.709, limited range,
/// chroma averaged over each pixel pair). `out` is cleared first.
pub fn rgb8_to_yuyv(rgb: &[u8], out: &mut Vec<u8>) {
    out.clear();
    for px in rgb.chunks_exact(6) {
        out.extend_from_slice(&yuyv_pair(px));
    }
}
