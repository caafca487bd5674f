//! Per-frame metadata shared by recordings, sources and the demuxer.
//!
//! A frame's [`Label`] says which lighting condition lit it: a condition index, the tracking frame
//! (uniform light, used for phase lock and alignment), or `Unknown` for an unlabelled source such
//! as a camera, whose phase the demuxer has to find itself.

use serde::de::{self, Visitor};
use serde::{Deserialize, Deserializer, Serialize, Serializer};
use std::fmt;

/// Which lighting condition a frame was taken under.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Label {
    /// Condition index `0..N` (into the recording's `conditions` list).
    Condition(u32),
    /// A tracking frame (uniform, brightest), one every `tracking_period` frames.
    Tracking,
    /// Not known: the demuxer must lock onto the phase.
    Unknown,
}

impl fmt::Display for Label {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Label::Condition(c) => write!(f, "condition {c}"),
            Label::Tracking => f.write_str("tracking"),
            Label::Unknown => f.write_str("unknown"),
        }
    }
}

/// JSON form: a number for a condition, `"tracking"`, or `null` for unknown.
impl Serialize for Label {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            Label::Condition(c) => s.serialize_u32(*c),
            Label::Tracking => s.serialize_str("tracking"),
            Label::Unknown => s.serialize_none(),
        }
    }
}

impl<'de> Deserialize<'de> for Label {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = Label;
            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str("a condition index (integer >= 0), \"tracking\", or null")
            }
            fn visit_u64<E: de::Error>(self, v: u64) -> Result<Label, E> {
                u32::try_from(v)
                    .map(Label::Condition)
                    .map_err(|_| E::custom(format!("condition index {v} is too large")))
            }
            fn visit_i64<E: de::Error>(self, v: i64) -> Result<Label, E> {
                u64::try_from(v)
                    .map_err(|_| E::custom(format!("condition index {v} is negative")))
                    .and_then(|v| self.visit_u64(v))
            }
            fn visit_str<E: de::Error>(self, v: &str) -> Result<Label, E> {
                if v == "tracking" {
                    Ok(Label::Tracking)
                } else {
                    Err(E::invalid_value(de::Unexpected::Str(v), &self))
                }
            }
            fn visit_none<E: de::Error>(self) -> Result<Label, E> {
                Ok(Label::Unknown)
            }
            fn visit_unit<E: de::Error>(self) -> Result<Label, E> {
                Ok(Label::Unknown)
            }
        }
        d.deserialize_any(V)
    }
}

/// What a source says about one frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FrameMeta {
    /// Frame counter of the capture (camera sequence number); consecutive frames differ by 1.
    pub index: u64,
    /// Capture time in seconds (any origin, increasing).
    pub timestamp: f64,
    /// Lighting condition, if the source knows it.
    pub label: Label,
}
