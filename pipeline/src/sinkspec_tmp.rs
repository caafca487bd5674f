//! TEMPORARY (replaced by `sink::spec` when the sink split lands): a parsed sink spec.
use crate::sink::{open_sink, Display8, Sink, SinkError};
use std::path::Path;

/// A sink spec (`exr:DIR`, `png:DIR`, `y4m:FILE|-`, `v4l2:DEV`, ...), checked when parsed.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SinkSpec {
    kind: String,
    arg: String,
}

impl std::str::FromStr for SinkSpec {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let allowed = "exr:DIR[/NAME.%06d.exr], exr-piz:…, png:DIR[/NAME.%06d.png], y4m:FILE|-, y4m420:FILE|-, or v4l2:DEVICE";
        match s.split_once(':') {
            Some((k, a))
                if !a.is_empty()
                    && ["exr", "exr-piz", "png", "y4m", "y4m420", "v4l2"].contains(&k) =>
            {
                Ok(Self {
                    kind: k.into(),
                    arg: a.into(),
                })
            }
            _ => Err(format!("sink `{s}`: expected {allowed}")),
        }
    }
}

impl std::fmt::Display for SinkSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}:{}", self.kind, self.arg)
    }
}

impl SinkSpec {
    /// Resolves a relative file or directory against `base` (not `-` or a device).
    pub fn resolve_relative(&mut self, base: &Path) {
        if self.arg != "-" && self.kind != "v4l2" && Path::new(&self.arg).is_relative() {
            self.arg = base.join(&self.arg).display().to_string();
        }
    }
    /// Opens the sink.
    pub fn open(
        &self,
        fps: f64,
        display: Display8,
        resume: bool,
    ) -> Result<Box<dyn Sink>, SinkError> {
        open_sink(&self.to_string(), fps, display, resume)
    }
}
