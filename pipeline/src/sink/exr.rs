//! The EXR sequence sink: half-float RGB files `DIR/NAME.%06d.exr` with `framesPerSecond`, Rec.709
//! `chromaticities` and the per-frame attributes, each written atomically; resumable.

use super::{
    check_fps, check_name, sequence_file_name, write_file, AttrValue, OutputFrame, Sink, SinkError,
};
use serde::Serialize;
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

/// EXR compression choice.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub enum ExrCompression {
    /// ZIP, 16 scan lines per block (default): blocks deflated in parallel at zlib level 1
    /// (`exr_zip.rs`).
    #[default]
    Zip,
    /// PIZ wavelet, good for noisy images.
    Piz,
    /// None.
    None,
}

/// Half-float RGB EXR sequence with `framesPerSecond`, Rec.709 `chromaticities` and the
/// per-frame attributes.
pub struct ExrSequenceSink {
    dir: PathBuf,
    name: String,
    compression: ExrCompression,
    fps: f64,
    resume: bool,
}

impl ExrSequenceSink {
    /// Writes `dir/name.%06d.exr` (creating `dir`).
    pub fn new(dir: impl AsRef<Path>, name: &str, fps: f64) -> Result<Self, SinkError> {
        let dir = dir.as_ref().to_path_buf();
        check_name(name)?;
        check_fps(fps)?;
        std::fs::create_dir_all(&dir).map_err(|source| SinkError::Io {
            path: dir.clone(),
            source,
        })?;
        Ok(Self {
            dir,
            name: name.to_string(),
            compression: ExrCompression::Zip,
            fps,
            resume: false,
        })
    }
    /// Chooses the compression.
    pub fn compression(mut self, c: ExrCompression) -> Self {
        self.compression = c;
        self
    }
    /// Skips steps whose file already exists.
    pub fn resume(mut self, on: bool) -> Self {
        self.resume = on;
        self
    }
    /// The path of `step`'s file.
    pub fn path_of(&self, step: u64) -> PathBuf {
        self.dir.join(sequence_file_name(&self.name, step, "exr"))
    }
}

/// Rec.709 / sRGB primaries and D65 white, as EXR chromaticities.
pub fn rec709_chromaticities() -> exr::meta::attribute::Chromaticities {
    use exr::math::Vec2;
    exr::meta::attribute::Chromaticities {
        red: Vec2(0.64, 0.33),
        green: Vec2(0.30, 0.60),
        blue: Vec2(0.15, 0.06),
        white: Vec2(0.3127, 0.3290),
    }
}

impl Sink for ExrSequenceSink {
    fn write(&mut self, f: &OutputFrame<'_>) -> Result<(), SinkError> {
        use exr::meta::attribute::{AttributeValue, Text};
        use exr::prelude::*;
        let path = self.path_of(f.step);
        let img = f.image;
        let (w, h) = (img.width(), img.height());
        let pixels = SpecificChannels::rgb(|p: Vec2<usize>| {
            let [r, g, b] = img.get(p.x(), p.y());
            (f16::from_f32(r), f16::from_f32(g), f16::from_f32(b))
        });
        let mut attrs = LayerAttributes {
            frames_per_second: Some(crate::recording::fps_rational(self.fps)),
            ..Default::default()
        };
        for (name, v) in f.attributes {
            let value = match v {
                AttrValue::Text(s) => AttributeValue::Text(Text::new_or_panic(s)),
                AttrValue::Float(x) => AttributeValue::F32(*x),
                AttrValue::FloatVec(xs) => AttributeValue::Custom {
                    kind: Text::from("floatvector"),
                    bytes: xs.iter().flat_map(|x| x.to_le_bytes()).collect(),
                },
            };
            attrs.other.insert(Text::new_or_panic(name), value);
        }
        let encoding = match self.compression {
            ExrCompression::Zip => Encoding::SMALL_LOSSLESS,
            ExrCompression::Piz => Encoding {
                compression: Compression::PIZ,
                blocks: Blocks::ScanLines,
                line_order: LineOrder::Increasing,
            },
            ExrCompression::None => Encoding::UNCOMPRESSED,
        };
        if self.compression == ExrCompression::Zip {
            let channels = ["B", "G", "R"]
                .into_iter()
                .map(|n| ChannelDescription::named(n, SampleType::F16))
                .collect();
            let mut header = exr::meta::header::Header::new(Text::from(""), (w, h), channels)
                .with_encoding(
                    Compression::ZIP16,
                    exr::meta::BlockDescription::ScanLines,
                    LineOrder::Increasing,
                )
                .with_attributes(attrs);
            header.shared_attributes.chromaticities = Some(rec709_chromaticities());
            let step = f.step;
            return write_file(&path, |file| {
                super::exr_zip::write(file, header, img).map_err(|source| SinkError::Exr {
                    path: path.clone(),
                    step,
                    source,
                })
            });
        }
        let layer = Layer::new((w, h), attrs, encoding, pixels);
        let mut image = exr::image::Image::from_layer(layer);
        image.attributes.chromaticities = Some(rec709_chromaticities());
        let step = f.step;
        write_file(&path, |file| {
            image
                .write()
                .to_buffered(file)
                .map_err(|source| SinkError::Exr {
                    path: path.clone(),
                    step,
                    source,
                })
        })
    }

    fn completed_steps(&self) -> BTreeSet<u64> {
        if !self.resume {
            return BTreeSet::new();
        }
        let prefix = format!("{}.", self.name);
        let Ok(rd) = std::fs::read_dir(&self.dir) else {
            return BTreeSet::new();
        };
        rd.filter_map(|e| e.ok())
            .filter_map(|e| {
                let n = e.file_name().into_string().ok()?;
                let digits = n.strip_prefix(&prefix)?.strip_suffix(".exr")?;
                (digits.len() >= 6 && digits.bytes().all(|b| b.is_ascii_digit()))
                    .then(|| digits.parse().ok())
                    .flatten()
            })
            .collect()
    }
}
