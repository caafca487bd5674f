//! The recorded-stream format: a directory with a JSON manifest, EXR frames and a fast-replay file.
//!
//! ```text
//! take01/
//!   manifest.json        what was recorded (below)
//!   frame.000000.exr     one half-float RGB EXR per frame (ZIP, scan lines), optional
//!   frame.000001.exr
//!   ...
//!   frames.rlf           the fast-replay form: every frame, f16 planar, uncompressed, optional
//! ```
//!
//! `manifest.json` (unknown fields are errors):
//!
//! ```json
//! {
//!   "format": "relume-recording",
//!   "version": 1,
//!   "width": 1920, "height": 1080, "fps": 600.0,
//!   "conditions": [{"name": "uniform"}, {"name": "sh_01"}],
//!   "tracking_period": 3,
//!   "fast_file": "frames.rlf",
//!   "frames": [
//!     {"index": 0, "timestamp": 0.0,      "condition": "tracking", "file": "frame.000000.exr"},
//!     {"index": 1, "timestamp": 0.001667, "condition": 0,          "file": "frame.000001.exr"},
//!     {"index": 2, "timestamp": 0.003333, "condition": 1,          "file": null}
//!   ]
//! }
//! ```
//!
//! * `conditions`: the N lighting conditions of one cycle; a frame's `condition` is an index into
//!   it, `"tracking"` for a tracking frame, or `null` for an unlabelled capture (then every frame
//!   must be `null`).
//! * Schedule: a cycle shows conditions `0, 1, …, N-1` in order. With `tracking_period` T, every
//!   T-th frame is a tracking frame and the frame after it shows condition 0, so T-1 is a multiple
//!   of N (T = N+1: one tracking frame per cycle). Without it (`null`), there are no tracking frames.
//! * `frames`: in capture order; `index` counts up by exactly 1 from the first entry, timestamps
//!   (seconds) strictly increase. `file` names the frame's EXR (`frame.%06d.exr` of its index),
//!   or is `null` when only the fast file holds the frame.
//! * `fast_file`: the fast-replay file (always `frames.rlf`) or `null`.
//!
//! The fast-replay file `frames.rlf`, all little-endian:
//!
//! | offset | size | field |
//! | --- | --- | --- |
//! | 0 | 8 | magic `RLMFAST1` |
//! | 8 | 4 | version, u32 = 1 |
//! | 12 | 4 | header size, u32 = 64 |
//! | 16 | 4 | width, u32 |
//! | 20 | 4 | height, u32 |
//! | 24 | 4 | channels, u32 = 3 |
//! | 28 | 4 | frame record header size, u32 = 32 |
//! | 32 | 8 | frame count, u64 (written by `finish`) |
//! | 40 | 8 | fps, f64 |
//! | 48 | 16 | reserved, zero |
//!
//! then, for each frame k at `64 + k*(32 + width*height*3*2)`: index u64, timestamp f64, label
//! i64 (`>= 0` condition, `-1` tracking, `-2` unknown), 8 reserved bytes, then the R, G and B
//! planes as f16, rows top to bottom. Every field is at a fixed offset, so the file can be
//! memory-mapped ([`Recording::open`] does) or read sequentially.
//!
//! [`RecordingWriter`] writes this (the simulator uses it); [`Recording::open`] reads and validates
//! it, and every error names the file, the frame and the field.

//!
//! One file per job: `manifest` (types and validation), `fast` (the fast file's encoding and
//! check), `exr_frames` (one frame as an EXR), `writer` ([`RecordingWriter`]) and `reader`
//! ([`Recording`]).

mod exr_frames;
mod fast;
mod manifest;
mod reader;
mod writer;

pub use exr_frames::{fps_rational, read_exr_frame};
pub use manifest::{validate_manifest, ConditionInfo, Manifest, ManifestFrame};
pub use reader::{Recording, ReplayForm};
pub use writer::{write_cycling, write_synthetic, RecordingMeta, RecordingWriter};

use crate::frame::Label;
use std::io;
use std::path::{Path, PathBuf};

/// `format` field of every manifest.
pub const FORMAT_NAME: &str = "relume-recording";
/// The manifest version this code reads and writes.
pub const FORMAT_VERSION: u32 = 1;
/// Manifest file name inside a recording directory.
pub const MANIFEST_FILE: &str = "manifest.json";
/// Fast-replay file name inside a recording directory.
pub const FAST_FILE: &str = "frames.rlf";
/// Magic bytes at the start of the fast-replay file.
pub const FAST_MAGIC: &[u8; 8] = b"RLMFAST1";
/// Size of the fast-replay file header.
pub const FAST_HEADER_SIZE: usize = 64;
/// Size of the per-frame record header in the fast-replay file.
pub const FAST_RECORD_HEADER_SIZE: usize = 32;

/// The EXR file name of frame `index`.
pub fn exr_file_name(index: u64) -> String {
    format!("frame.{index:06}.exr")
}

/// Errors reading, validating or writing a recording. Each names the file and, where it applies,
/// the frame index and the manifest field.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RecordingError {
    /// A file could not be read or written.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: io::Error,
    },
    /// `manifest.json` is not valid JSON of the manifest's shape (this includes unknown fields).
    #[error("{}: {source} (see pipeline/RECORDING.md for the manifest format)", path.display())]
    ManifestParse {
        /// The manifest.
        path: PathBuf,
        /// serde's message, with line and column.
        source: serde_json::Error,
    },
    /// The manifest's version is not one this build reads.
    #[error("{}: field `version` is {found}, this build reads version {supported}", path.display())]
    UnsupportedVersion {
        /// The manifest.
        path: PathBuf,
        /// Version in the file.
        found: u32,
        /// Version supported.
        supported: u32,
    },
    /// A field has a value out of its allowed range.
    #[error("{}: field `{field}` = {value}: {expected}", path.display())]
    InvalidField {
        /// The manifest (or fast file).
        path: PathBuf,
        /// The field, e.g. `frames[12].timestamp`.
        field: String,
        /// The value found.
        value: String,
        /// What is allowed.
        expected: String,
    },
    /// A frame names a condition the manifest does not have.
    #[error("{}: frame {frame}: condition {condition} is not among the {count} conditions (0..{count})", path.display())]
    UnknownCondition {
        /// The manifest.
        path: PathBuf,
        /// Frame index.
        frame: u64,
        /// Condition index found.
        condition: u32,
        /// Number of conditions.
        count: usize,
    },
    /// Frame indices skip one or more frames.
    #[error("{}: frames[{position}]: index {found} skips frame(s) {expected}..{found}; indices must count up by 1", path.display())]
    SkippedIndex {
        /// The manifest.
        path: PathBuf,
        /// Position in `frames`.
        position: usize,
        /// Index expected there.
        expected: u64,
        /// Index found.
        found: u64,
    },
    /// A frame index appears again (or goes backwards).
    #[error("{}: frames[{position}]: index {found} repeats or goes back (expected {expected})", path.display())]
    DuplicateIndex {
        /// The manifest.
        path: PathBuf,
        /// Position in `frames`.
        position: usize,
        /// Index expected there.
        expected: u64,
        /// Index found.
        found: u64,
    },
    /// The labels do not follow the schedule (conditions in order, tracking every T frames).
    #[error("{}: frame {frame}: label is {found}, but the schedule says {expected}", path.display())]
    ScheduleViolation {
        /// The manifest.
        path: PathBuf,
        /// Frame index.
        frame: u64,
        /// Label the schedule predicts.
        expected: Label,
        /// Label found.
        found: Label,
    },
    /// A frame file has a different size from the manifest's.
    #[error("{}: frame {frame} is {}x{}, the manifest says {}x{}", path.display(), found.0, found.1, expected.0, expected.1)]
    SizeMismatch {
        /// The frame file.
        path: PathBuf,
        /// Frame index.
        frame: u64,
        /// Manifest size.
        expected: (usize, usize),
        /// File size.
        found: (usize, usize),
    },
    /// The fast-replay file disagrees with itself or with the manifest.
    #[error("{}: {what}", path.display())]
    FastFile {
        /// The fast file.
        path: PathBuf,
        /// What is wrong.
        what: String,
    },
    /// An EXR frame could not be decoded or encoded.
    #[error("{}: frame {frame}: {source}", path.display())]
    Exr {
        /// The frame file.
        path: PathBuf,
        /// Frame index.
        frame: u64,
        /// The exr crate's error.
        source: exr::error::Error,
    },
    /// A frame number beyond the recording was asked for.
    #[error("{}: no frame at position {position} (the recording has {count})", path.display())]
    NoSuchFrame {
        /// The recording directory.
        path: PathBuf,
        /// Position asked for.
        position: usize,
        /// Number of frames.
        count: usize,
    },
}

impl RecordingError {
    /// An I/O error on `path`.
    fn io_at(path: PathBuf, source: io::Error) -> Self {
        Self::Io { path, source }
    }
    fn io(path: &Path) -> impl FnOnce(io::Error) -> Self + '_ {
        move |source| Self::Io {
            path: path.to_path_buf(),
            source,
        }
    }
    fn field(path: &Path, field: impl Into<String>, value: impl ToString, expected: &str) -> Self {
        Self::InvalidField {
            path: path.to_path_buf(),
            field: field.into(),
            value: value.to_string(),
            expected: expected.to_string(),
        }
    }
}

/// The label the schedule gives the frame `offset` frames after a cycle start (`offset` 0 is the
/// tracking frame when there is one, else condition 0).
pub fn schedule_label(offset: u64, conditions: usize, tracking_period: Option<u32>) -> Label {
    match tracking_period {
        Some(t) => {
            let p = offset % t as u64;
            if p == 0 {
                Label::Tracking
            } else {
                Label::Condition(((p - 1) % conditions as u64) as u32)
            }
        }
        None => Label::Condition((offset % conditions as u64) as u32),
    }
}
