//! [`SinkSpec`]: where relit frames go, as a closed choice parsed once (from a run file or the
//! command line) and printed back in the same grammar.
//!
//! | spec | sink |
//! | --- | --- |
//! | `exr:DIR`, `exr:DIR/NAME.%06d.exr` | EXR sequence, ZIP (`exr-piz:` PIZ, `exr-none:` uncompressed) |
//! | `png:DIR`, `png:DIR/NAME.%06d.png` | PNG sequence |
//! | `y4m:FILE`, `y4m:-` (stdout) | Y4M, 4:4:4 (`y4m420:` for 4:2:0 `C420jpeg`) |
//! | `v4l2:DEVICE` | V4L2 loopback (feature `v4l2`) |
//!
//! `NAME` defaults to `frame`. `Display` writes the full pattern form, which parses back to the
//! same spec.

use super::{check_name, ExrCompression, SinkError, Y4mChroma};
use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;

/// The forms a sink spec may take (used in parse errors).
pub const SINK_SPEC_FORMS: &str = "exr:DIR[/NAME.%06d.exr], exr-piz:…, exr-none:…, \
                                   png:DIR[/NAME.%06d.png], y4m:FILE|-, y4m420:FILE|-, \
                                   or v4l2:DEVICE";

/// Where relit frames go; [`super::open`] makes the sink.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SinkSpec {
    /// `DIR/NAME.%06d.exr`.
    Exr {
        /// Directory (created).
        dir: PathBuf,
        /// File name prefix.
        name: String,
        /// Compression.
        compression: ExrCompression,
    },
    /// `DIR/NAME.%06d.png`.
    Png {
        /// Directory (created).
        dir: PathBuf,
        /// File name prefix.
        name: String,
    },
    /// A Y4M stream to `path` (`-`: stdout).
    Y4m {
        /// File, or `-`.
        path: PathBuf,
        /// Chroma layout.
        chroma: Y4mChroma,
    },
    /// A V4L2 loopback device.
    V4l2 {
        /// e.g. `/dev/video2`.
        device: String,
    },
}

fn bad(spec: &str, why: &str) -> SinkError {
    SinkError::InvalidOption {
        option: "sink".into(),
        value: spec.into(),
        expected: format!("{why}; allowed: {SINK_SPEC_FORMS}"),
    }
}

/// `DIR` (files `DIR/frame.%06d.EXT`) or a pattern `DIR/NAME.%06d.EXT`.
fn dir_and_name(spec: &str, arg: &str, ext: &str) -> Result<(PathBuf, String), SinkError> {
    let p = Path::new(arg);
    let file = p.file_name().map(|n| n.to_string_lossy().into_owned());
    let Some(file) = file.filter(|n| n.contains("%06d")) else {
        return Ok((p.to_path_buf(), "frame".into()));
    };
    let suffix = format!(".%06d.{ext}");
    let Some(name) = file.strip_suffix(&suffix) else {
        return Err(bad(spec, &format!("a file pattern must be NAME{suffix}")));
    };
    check_name(name).map_err(|_| bad(spec, "the file name prefix before `.%06d` is empty"))?;
    let dir = match p.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    Ok((dir, name.to_string()))
}

impl FromStr for SinkSpec {
    type Err = SinkError;

    fn from_str(spec: &str) -> Result<Self, SinkError> {
        let Some((kind, arg)) = spec.split_once(':') else {
            return Err(bad(spec, "no `KIND:` prefix"));
        };
        if arg.is_empty() {
            return Err(bad(spec, &format!("`{kind}:` needs a path")));
        }
        let exr = |compression| {
            let (dir, name) = dir_and_name(spec, arg, "exr")?;
            Ok(SinkSpec::Exr {
                dir,
                name,
                compression,
            })
        };
        let y4m = |chroma| SinkSpec::Y4m {
            path: PathBuf::from(arg),
            chroma,
        };
        match kind {
            "exr" => exr(ExrCompression::Zip),
            "exr-piz" => exr(ExrCompression::Piz),
            "exr-none" => exr(ExrCompression::None),
            "png" => {
                let (dir, name) = dir_and_name(spec, arg, "png")?;
                Ok(SinkSpec::Png { dir, name })
            }
            "y4m" => Ok(y4m(Y4mChroma::C444)),
            "y4m420" => Ok(y4m(Y4mChroma::C420Jpeg)),
            "v4l2" => Ok(SinkSpec::V4l2 { device: arg.into() }),
            _ => Err(bad(spec, &format!("unknown sink kind `{kind}`"))),
        }
    }
}

impl fmt::Display for SinkSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SinkSpec::Exr {
                dir,
                name,
                compression,
            } => {
                let kind = match compression {
                    ExrCompression::Zip => "exr",
                    ExrCompression::Piz => "exr-piz",
                    ExrCompression::None => "exr-none",
                };
                write!(
                    f,
                    "{kind}:{}",
                    dir.join(format!("{name}.%06d.exr")).display()
                )
            }
            SinkSpec::Png { dir, name } => {
                write!(f, "png:{}", dir.join(format!("{name}.%06d.png")).display())
            }
            SinkSpec::Y4m { path, chroma } => {
                let kind = match chroma {
                    Y4mChroma::C444 => "y4m",
                    Y4mChroma::C420Jpeg => "y4m420",
                };
                write!(f, "{kind}:{}", path.display())
            }
            SinkSpec::V4l2 { device } => write!(f, "v4l2:{device}"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(s: &str) -> SinkSpec {
        s.parse().unwrap_or_else(|e| panic!("{s}: {e}"))
    }

    #[test]
    fn every_form_parses() {
        assert_eq!(
            parse("exr:out"),
            SinkSpec::Exr {
                dir: "out".into(),
                name: "frame".into(),
                compression: ExrCompression::Zip
            }
        );
        assert_eq!(
            parse("exr-piz:a/b/take.%06d.exr"),
            SinkSpec::Exr {
                dir: "a/b".into(),
                name: "take".into(),
                compression: ExrCompression::Piz
            }
        );
        assert_eq!(
            parse("exr-none:take.%06d.exr"),
            SinkSpec::Exr {
                dir: ".".into(),
                name: "take".into(),
                compression: ExrCompression::None
            }
        );
        assert_eq!(
            parse("png:../x/relit.%06d.png"),
            SinkSpec::Png {
                dir: "../x".into(),
                name: "relit".into()
            }
        );
        assert_eq!(
            parse("y4m:-"),
            SinkSpec::Y4m {
                path: "-".into(),
                chroma: Y4mChroma::C444
            }
        );
        assert_eq!(
            parse("y4m420:/tmp/o.y4m"),
            SinkSpec::Y4m {
                path: "/tmp/o.y4m".into(),
                chroma: Y4mChroma::C420Jpeg
            }
        );
        assert_eq!(
            parse("v4l2:/dev/video2"),
            SinkSpec::V4l2 {
                device: "/dev/video2".into()
            }
        );
    }

    #[test]
    fn display_round_trips() {
        for s in [
            "exr:out",
            "exr:out/",
            "exr:a/b/take.%06d.exr",
            "exr-piz:x",
            "exr-none:take.%06d.exr",
            "png:dir",
            "png:/abs/dir/p.%06d.png",
            "y4m:-",
            "y4m:out.y4m",
            "y4m420:-",
            "v4l2:/dev/video9",
        ] {
            let spec = parse(s);
            let text = spec.to_string();
            assert_eq!(parse(&text), spec, "{s} -> {text}");
            assert_eq!(parse(&text).to_string(), text, "{s}: display is stable");
        }
        assert_eq!(parse("exr:out").to_string(), "exr:out/frame.%06d.exr");
        assert_eq!(parse("y4m420:-").to_string(), "y4m420:-");
    }

    #[test]
    fn every_error_names_the_spec_and_the_allowed_forms() {
        for (spec, why) in [
            ("nope", "no `KIND:` prefix"),
            ("exr:", "`exr:` needs a path"),
            ("y4m:", "`y4m:` needs a path"),
            ("mp4:x", "unknown sink kind `mp4`"),
            ("exr:d/x.%06d.png", "a file pattern must be NAME.%06d.exr"),
            ("png:d/x.%06d", "a file pattern must be NAME.%06d.png"),
            ("png:d/.%06d.png", "prefix before `.%06d` is empty"),
        ] {
            let e = spec.parse::<SinkSpec>().unwrap_err();
            let msg = e.to_string();
            assert!(
                matches!(&e, SinkError::InvalidOption { option, value, .. }
                    if option == "sink" && value == spec),
                "{spec}: {e:?}"
            );
            assert!(msg.contains(&format!("{spec:?}")), "{spec}: {msg}");
            assert!(msg.contains(why), "{spec}: {msg}");
            assert!(msg.contains(SINK_SPEC_FORMS), "{spec}: {msg}");
        }
    }
}
