//! Sinks: where relit frames go. EXR and PNG sequences, Y4M to a file or stdout, a V4L2 loopback
//! device (feature `v4l2`), and an in-memory collector for tests and tools.
//!
//! A sink gets frames in step order from the run's reorder buffer ([`crate::run`]). File sinks
//! name files by step (`name.%06d.ext`) and write each atomically (temporary name in the same
//! directory, then rename), so an interrupted run leaves only whole files, and an EXR sink can
//! resume: [`Sink::completed_steps`] tells the run which steps to skip.
//!
//! Tone mapping and sRGB encoding happen only at 8-bit sinks (PNG, Y4M, V4L2), as named options
//! ([`ToneMap`], `exposure` in stops).
//!
//! Where frames go is a [`SinkSpec`] (parsed once from `exr:DIR`, `png:DIR`, `y4m:FILE`, …) that
//! [`open`] turns into a sink; [`open_sink`] does both. One file per sink: `exr` (its parallel ZIP writer in `exr_zip`), `png`, `y4m`,
//! `v4l2`, `collect`; `display` holds the 8-bit display transform of whole images, `ycbcr` the
//! one-pass row-parallel Y'CbCr encode of the Y4M and V4L2 sinks, and `spec` the spec grammar.
//! The pixel arithmetic under them (exposure, tone map, the sRGB code table, the BT.709 4:2:0
//! matrix, the 4:2:0 band encode of the detail form) is `relume_color`'s, re-exported here.

mod collect;
mod display;
mod exr;
mod exr_zip;
mod png;
mod spec;
#[cfg(feature = "v4l2")]
mod v4l2;
mod y4m;
mod ycbcr;

pub use self::exr::{rec709_chromaticities, ExrCompression, ExrSequenceSink};
pub use collect::{CollectSink, Collected};
pub use display::{rgb8_to_yuyv, to_rgb8};
pub use png::PngSequenceSink;
pub use relume_color::{encode_420_band, srgb_encode, Display8, Encode8, ToneMap, UnknownToneMap};
pub use spec::{SinkSpec, SINK_SPEC_FORMS};
#[cfg(feature = "v4l2")]
pub use v4l2::V4l2LoopbackSink;
pub use y4m::{to_ycbcr_planes, Y4mChroma, Y4mSink};
pub use ycbcr::encode_420_two_pass;

use crate::image::Image;
use crate::util::write_atomic;
use serde::Serialize;
use std::collections::BTreeSet;
use std::io;
use std::path::{Path, PathBuf};

/// A per-frame attribute supplied by the step processor (e.g. fitted weights, EM rotation).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub enum AttrValue {
    /// A string (EXR `string`).
    Text(String),
    /// One float (EXR `float`).
    Float(f32),
    /// A list of floats (EXR `floatvector`, as OpenEXR's `FloatVectorAttribute`).
    FloatVec(Vec<f32>),
}

/// One relit frame handed to a sink.
#[derive(Debug, Clone, Copy)]
pub struct OutputFrame<'a> {
    /// Time step number (file names use it).
    pub step: u64,
    /// Output frame number: frames written before this one in this run.
    pub sequence: u64,
    /// Time of the step, seconds.
    pub timestamp: f64,
    /// Linear Rec.709 RGB.
    pub image: &'a Image<f32>,
    /// Named attributes for this frame.
    pub attributes: &'a [(String, AttrValue)],
}

/// One relit frame already encoded as full-range BT.709 Y'CbCr 4:2:0 (the Y4M sink's `C420jpeg`
/// planes: Y' `width·height`, then Cb and Cr, each `width/2·height/2`) after the display transform
/// the sink named in [`Sink::takes_ycc420`]: what the fused relight-and-encode of the 4:2:0 detail
/// form hands a sink.
#[derive(Debug, Clone, Copy)]
pub struct EncodedFrame<'a> {
    /// Time step number.
    pub step: u64,
    /// Output frame number: frames written before this one in this run.
    pub sequence: u64,
    /// Time of the step, seconds.
    pub timestamp: f64,
    /// Frame size (even).
    pub width: usize,
    pub height: usize,
    /// The planes.
    pub planes: &'a [u8],
    /// Named attributes for this frame.
    pub attributes: &'a [(String, AttrValue)],
}

/// Sink errors; each names the file or device, and the step where it applies.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SinkError {
    /// Writing failed.
    #[error("{}: {source}", path.display())]
    Io {
        /// File (or `-` for stdout).
        path: PathBuf,
        /// Cause.
        source: io::Error,
    },
    /// EXR encoding failed.
    #[error("{}: step {step}: {source}", path.display())]
    Exr {
        /// File.
        path: PathBuf,
        /// Step.
        step: u64,
        /// Cause.
        source: ::exr::error::Error,
    },
    /// PNG encoding failed.
    #[error("{}: step {step}: {source}", path.display())]
    Png {
        /// File.
        path: PathBuf,
        /// Step.
        step: u64,
        /// Cause.
        source: image::ImageError,
    },
    /// A frame's size differs from the stream's (Y4M and V4L2 fix the size at the first frame).
    #[error("{}: step {step}: frame is {}x{}, the stream is {}x{}", path.display(), found.0, found.1, expected.0, expected.1)]
    SizeChanged {
        /// Output.
        path: PathBuf,
        /// Step.
        step: u64,
        /// Stream size.
        expected: (usize, usize),
        /// Frame size.
        found: (usize, usize),
    },
    /// An option is out of range or a spec cannot be parsed.
    #[error("sink: `{option}` = {value:?}: {expected}")]
    InvalidOption {
        /// Option name.
        option: String,
        /// Value given.
        value: String,
        /// What is allowed.
        expected: String,
    },
    /// A device could not be used.
    #[error("{device}: {message}")]
    Device {
        /// Device path.
        device: String,
        /// What went wrong and what to do.
        message: String,
    },
    /// A caller-supplied sink failed.
    #[error("sink: step {step}: {message}")]
    Other {
        /// Step.
        step: u64,
        /// Message.
        message: String,
    },
}

/// Where relit frames go, in step order.
pub trait Sink: Send {
    /// Writes one frame.
    fn write(&mut self, frame: &OutputFrame<'_>) -> Result<(), SinkError>;
    /// Flushes and closes at the end of the run.
    fn finish(&mut self) -> Result<(), SinkError> {
        Ok(())
    }
    /// Steps already written by an earlier run (resume); asked once, before the run starts.
    fn completed_steps(&self) -> BTreeSet<u64> {
        BTreeSet::new()
    }
    /// The display transform, if this sink writes full-range BT.709 Y'CbCr 4:2:0 and also takes
    /// frames already encoded so ([`Sink::write_ycc420`]); asked once, before the run starts.
    /// A sink that wraps another must forward this only if it forwards `write_ycc420` too.
    fn takes_ycc420(&self) -> Option<Display8> {
        None
    }
    /// Writes one frame already encoded as 4:2:0 planes (only called when
    /// [`Sink::takes_ycc420`] said so).
    fn write_ycc420(&mut self, frame: &EncodedFrame<'_>) -> Result<(), SinkError> {
        Err(SinkError::Other {
            step: frame.step,
            message: "this sink does not take 4:2:0 planes".into(),
        })
    }
}

impl<S: Sink + ?Sized> Sink for Box<S> {
    fn write(&mut self, frame: &OutputFrame<'_>) -> Result<(), SinkError> {
        (**self).write(frame)
    }
    fn finish(&mut self) -> Result<(), SinkError> {
        (**self).finish()
    }
    fn completed_steps(&self) -> BTreeSet<u64> {
        (**self).completed_steps()
    }
    fn takes_ycc420(&self) -> Option<Display8> {
        (**self).takes_ycc420()
    }
    fn write_ycc420(&mut self, frame: &EncodedFrame<'_>) -> Result<(), SinkError> {
        (**self).write_ycc420(frame)
    }
}

/// `name.%06d.ext`.
pub fn sequence_file_name(name: &str, step: u64, ext: &str) -> String {
    format!("{name}.{step:06}.{ext}")
}

fn check_name(name: &str) -> Result<(), SinkError> {
    if name.is_empty() || name.contains(['/', '\\']) {
        return Err(SinkError::InvalidOption {
            option: "name".into(),
            value: name.into(),
            expected: "a non-empty file name prefix without path separators".into(),
        });
    }
    Ok(())
}

fn check_fps(fps: f64) -> Result<(), SinkError> {
    if !(fps.is_finite() && fps > 0.0) {
        return Err(SinkError::InvalidOption {
            option: "fps".into(),
            value: fps.to_string(),
            expected: "a positive number".into(),
        });
    }
    Ok(())
}

/// [`write_atomic`] for a sink's output file: I/O errors name the file being written.
fn write_file(
    path: &Path,
    write: impl FnOnce(&mut std::io::BufWriter<std::fs::File>) -> Result<(), SinkError>,
) -> Result<(), SinkError> {
    write_atomic(path, |path, source| SinkError::Io { path, source }, write)
}

/// Opens the sink `spec` names. `fps` is the output (step) rate (EXR metadata, Y4M header);
/// `display` is the 8-bit display transform (PNG, Y4M, V4L2); `resume` makes an EXR sequence skip
/// steps whose file exists.
pub fn open(
    spec: &SinkSpec,
    fps: f64,
    display: Display8,
    resume: bool,
) -> Result<Box<dyn Sink>, SinkError> {
    Ok(match spec {
        SinkSpec::Exr {
            dir,
            name,
            compression,
        } => Box::new(
            ExrSequenceSink::new(dir, name, fps)?
                .compression(*compression)
                .resume(resume),
        ),
        SinkSpec::Png { dir, name } => Box::new(PngSequenceSink::new(dir, name, display)?),
        SinkSpec::Y4m { path, chroma } => Box::new(Y4mSink::new(path, fps, *chroma, display)?),
        #[cfg(feature = "v4l2")]
        SinkSpec::V4l2 { device } => Box::new(V4l2LoopbackSink::new(device, display)?),
        #[cfg(not(feature = "v4l2"))]
        SinkSpec::V4l2 { device } => {
            return Err(SinkError::Device {
                device: device.clone(),
                message: "V4L2 output needs relume built with `--features v4l2`".into(),
            })
        }
    })
}

/// Parses `spec` ([`SinkSpec`]'s grammar) and [`open`]s it.
pub fn open_sink(
    spec: &str,
    fps: f64,
    display: Display8,
    resume: bool,
) -> Result<Box<dyn Sink>, SinkError> {
    open(&spec.parse()?, fps, display, resume)
}
