//! relume-ingest: studio captures into relume's runtime.
//!
//! - [`pattern`]: numbered frame files (`cam.%06d.exr`, `cam.####.png`, globs) with `start` and
//!   `step`;
//! - [`decode`]: still frames to code values with maintained decoders (`exr`, `image` for TIFF and
//!   PNG, FFmpeg for DPX);
//! - [`ffmpeg`]: video files through the `ffmpeg` and `ffprobe` programs, at the source's bit
//!   depth, with the container's timestamps;
//! - [`camera`]: the camera model between decoder and demuxer (black and white levels, scale,
//!   transfer, matrix or white balance, demosaic of raw Bayer frames; saturated pixels counted);
//! - [`source`]: [`SequenceSource`] and [`VideoSource`], unlabelled frame sources for the
//!   demuxer's phase lock.
//!
//! Errors separate what relume does not support ([`IngestError::Unsupported`]) from broken input
//! ([`IngestError::Invalid`]), I/O, a missing tool and a schedule the capture does not fit; each
//! names the file.

pub mod camera;
pub mod decode;
pub mod ffmpeg;
pub mod pattern;
pub mod source;

pub use camera::{Camera, CameraSettings};
pub use decode::RawFrame;
pub use pattern::{resolve, FrameFiles};
pub use source::{CaptureSchedule, IngestStats, SequenceSource, StatsHandle, VideoSource};

use std::path::PathBuf;

/// Errors of a capture source.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum IngestError {
    /// A sequence pattern that is malformed or matches no file.
    #[error("sequence `{pattern}`: {message}")]
    Pattern {
        /// The pattern as given.
        pattern: String,
        /// What is wrong.
        message: String,
    },
    /// A format, pixel type or feature relume does not read.
    #[error("{}: unsupported: {what}", path.display())]
    Unsupported {
        /// The file.
        path: PathBuf,
        /// What is not supported, and what is.
        what: String,
    },
    /// A file that cannot be decoded (truncated, corrupt) or does not fit the capture.
    #[error("{}: {message}", path.display())]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// Reading a file failed.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// An outside program (FFmpeg) is missing or failed to start.
    #[error("{tool}: {message}")]
    Tool {
        /// The program.
        tool: String,
        /// What happened and what to do.
        message: String,
    },
    /// The camera settings are invalid or do not fit the file (a Bayer pattern for an RGB file).
    #[error("{message}")]
    Camera {
        /// What is wrong, naming the file or the setting.
        message: String,
    },
    /// The run file's schedule does not fit the capture.
    #[error("schedule: {message}")]
    Schedule {
        /// What does not fit.
        message: String,
    },
}
