//! Linear to display for the 8-bit sinks: exposure (stops), a named tone map ([`ToneMap`]), the
//! piecewise sRGB encoding ([`srgb_encode`]) through a lookup table ([`Encode8`]).

use super::SinkError;
use crate::image::{Image, Layout};
use serde::{Deserialize, Serialize};

/// Tone-mapping operator for 8-bit sinks, applied after exposure and before sRGB encoding.
/// Serde (and `FromStr`) use the lowercase names `clamp` and `reinhard`, so a run file can hold it
/// typed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ToneMap {
    /// Clip to [0, 1].
    #[default]
    Clamp,
    /// Reinhard `x / (1 + x)` per channel.
    Reinhard,
}

impl std::str::FromStr for ToneMap {
    type Err = SinkError;
    fn from_str(s: &str) -> Result<Self, SinkError> {
        match s {
            "clamp" => Ok(ToneMap::Clamp),
            "reinhard" => Ok(ToneMap::Reinhard),
            _ => Err(SinkError::InvalidOption {
                option: "tonemap".into(),
                value: s.into(),
                expected: "`clamp` or `reinhard`".into(),
            }),
        }
    }
}

/// Linear → display: exposure (stops), tone map, piecewise sRGB encode, 8 bits.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Display8 {
    /// Tone-mapping operator.
    pub tonemap: ToneMap,
    /// Exposure in stops (multiplies by `2^exposure`).
    pub exposure: f32,
}

impl Default for Display8 {
    fn default() -> Self {
        Self {
            tonemap: ToneMap::Clamp,
            exposure: 0.0,
        }
    }
}

/// Piecewise sRGB encoding of a linear value in [0, 1].
pub fn srgb_encode(v: f32) -> f32 {
    if v <= 0.003_130_8 {
        12.92 * v
    } else {
        1.055 * v.powf(1.0 / 2.4) - 0.055
    }
}

/// A [`Display8`] ready to apply: exposure and tone map, then the 8-bit sRGB code through an
/// 8 KB table ([`super::srgb8`], equal to the 65 536-entry table of `round(srgb(i/65535)·255)`
/// at every index; AVX2 for slices).
#[derive(Clone)]
pub struct Encode8 {
    display: Display8,
    scale: f32,
    table: super::srgb8::CodeTable,
}

impl Encode8 {
    /// Builds the table.
    pub fn new(display: Display8) -> Self {
        Self {
            display,
            scale: display.exposure.exp2(),
            table: super::srgb8::CodeTable::new(),
        }
    }

    /// The settings.
    pub fn display(&self) -> Display8 {
        self.display
    }

    /// One linear sample to 8-bit sRGB (NaN and negatives to 0).
    #[inline]
    pub fn encode(&self, v: f32) -> u8 {
        self.table
            .code(super::srgb8::index(v, self.scale, self.display.tonemap))
    }

    /// Encodes linear samples `v` into `out` (the same bytes as [`Encode8::encode`] on each),
    /// 8 at a time with AVX2 where the CPU has it.
    ///
    /// # Panics
    /// If `out.len() != v.len()`.
    pub fn encode_slice(&self, v: &[f32], out: &mut [u8]) {
        super::srgb8::encode_slice(&self.table, self.scale, self.display.tonemap, v, out);
    }

    /// Interleaved 8-bit sRGB of an image.
    pub fn to_rgb8(&self, img: &Image<f32>, out: &mut Vec<u8>) {
        let (w, h) = (img.width(), img.height());
        out.clear();
        out.reserve(w * h * 3);
        match img.layout() {
            Layout::Interleaved => out.extend(img.data().iter().map(|&v| self.encode(v))),
            Layout::Planar => {
                let n = w * h;
                let d = img.data();
                let (r, rest) = d.split_at(n);
                let (g, b) = rest.split_at(n);
                for ((&r, &g), &b) in r.iter().zip(g).zip(b) {
                    out.extend_from_slice(&[self.encode(r), self.encode(g), self.encode(b)]);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, Deserialize)]
    struct Holder {
        tone_map: ToneMap,
    }

    #[test]
    fn tone_map_deserializes_from_lowercase_names_only() {
        for (text, want) in [("clamp", ToneMap::Clamp), ("reinhard", ToneMap::Reinhard)] {
            let h: Holder = serde_json::from_str(&format!("{{\"tone_map\": \"{text}\"}}")).unwrap();
            assert_eq!(h.tone_map, want);
            assert_eq!(text.parse::<ToneMap>().unwrap(), want);
            assert_eq!(serde_json::to_string(&want).unwrap(), format!("\"{text}\""));
        }
        let e = serde_json::from_str::<Holder>("{\"tone_map\": \"Reinhard\"}").unwrap_err();
        assert!(e.to_string().contains("clamp"), "{e}");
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
