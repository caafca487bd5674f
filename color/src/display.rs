//! Linear to display for 8-bit outputs: exposure (stops), a named tone map ([`ToneMap`]), the
//! piecewise sRGB encoding ([`srgb_encode`]) through a lookup table ([`Encode8`]).

use serde::{Deserialize, Serialize};

/// Tone-mapping operator for 8-bit outputs, applied after exposure and before sRGB encoding.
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

/// A string that names no [`ToneMap`] (the `FromStr` error).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown tone map {value:?}: expected `clamp` or `reinhard`")]
pub struct UnknownToneMap {
    /// The string given.
    pub value: String,
}

impl std::str::FromStr for ToneMap {
    type Err = UnknownToneMap;
    fn from_str(s: &str) -> Result<Self, UnknownToneMap> {
        match s {
            "clamp" => Ok(ToneMap::Clamp),
            "reinhard" => Ok(ToneMap::Reinhard),
            _ => Err(UnknownToneMap { value: s.into() }),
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
/// 8 KB table (the crate's `srgb8` module, equal to the 65 536-entry table of
/// `round(srgb(i/65535)·255)` at every index; AVX2 for slices).
#[derive(Clone)]
pub struct Encode8 {
    display: Display8,
    scale: f32,
    table: crate::srgb8::CodeTable,
}

impl Encode8 {
    /// Builds the table.
    pub fn new(display: Display8) -> Self {
        Self {
            display,
            scale: display.exposure.exp2(),
            table: crate::srgb8::CodeTable::new(),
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
            .code(crate::srgb8::index(v, self.scale, self.display.tonemap))
    }

    /// Encodes linear samples `v` into `out` (the same bytes as [`Encode8::encode`] on each),
    /// 8 at a time with AVX2 where the CPU has it.
    ///
    /// # Panics
    /// If `out.len() != v.len()`.
    pub fn encode_slice(&self, v: &[f32], out: &mut [u8]) {
        crate::srgb8::encode_slice(&self.table, self.scale, self.display.tonemap, v, out);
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

    #[test]
    fn an_unknown_tone_map_names_the_value_and_the_allowed_names() {
        let e = "Reinhard".parse::<ToneMap>().unwrap_err();
        assert_eq!(
            e,
            UnknownToneMap {
                value: "Reinhard".into()
            }
        );
        let msg = e.to_string();
        for part in ["\"Reinhard\"", "`clamp`", "`reinhard`"] {
            assert!(msg.contains(part), "{msg}");
        }
    }
}
