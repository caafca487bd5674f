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
//!   "conditions": [{"name": "uniform"}, {"name": "sh1m1"}],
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

use crate::frame::{FrameMeta, Label};
use crate::image::{BufferPool, Frame, Image, Layout, Sample};
use crate::util::write_atomic;
use half::f16;
use serde::{Deserialize, Serialize};
use std::fs::File;
use std::io::{self, BufWriter, Seek, SeekFrom, Write};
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

/// One lighting condition.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConditionInfo {
    /// Human-readable name (unique within the recording), e.g. `sh2m1` or `local03`.
    pub name: String,
}

/// One frame's manifest entry.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ManifestFrame {
    /// Capture frame counter.
    pub index: u64,
    /// Capture time, seconds.
    pub timestamp: f64,
    /// Condition index, `"tracking"`, or `null`.
    pub condition: Label,
    /// EXR file name, or `null` if only the fast file has it.
    pub file: Option<String>,
}

impl ManifestFrame {
    /// The frame's metadata as a source yields it.
    pub fn meta(&self) -> FrameMeta {
        FrameMeta {
            index: self.index,
            timestamp: self.timestamp,
            label: self.condition,
        }
    }
}

/// `manifest.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// Always [`FORMAT_NAME`].
    pub format: String,
    /// [`FORMAT_VERSION`].
    pub version: u32,
    /// Frame width, pixels.
    pub width: u32,
    /// Frame height, pixels.
    pub height: u32,
    /// Capture frame rate, frames per second.
    pub fps: f64,
    /// The N conditions of one cycle.
    pub conditions: Vec<ConditionInfo>,
    /// Frames from one tracking frame to the next, or `null`.
    pub tracking_period: Option<u32>,
    /// Fast-replay file name ([`FAST_FILE`]) or `null`.
    pub fast_file: Option<String>,
    /// Every frame, in capture order.
    pub frames: Vec<ManifestFrame>,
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

/// What a recording holds, given to [`RecordingWriter::create`].
#[derive(Debug, Clone, PartialEq)]
pub struct RecordingMeta {
    /// Frame width.
    pub width: u32,
    /// Frame height.
    pub height: u32,
    /// Capture frame rate.
    pub fps: f64,
    /// Condition names, one per condition of a cycle.
    pub conditions: Vec<String>,
    /// Tracking-frame period, if any.
    pub tracking_period: Option<u32>,
    /// Write one EXR per frame.
    pub write_exr: bool,
    /// Write the fast-replay file.
    pub write_fast: bool,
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

fn check_meta(path: &Path, m: &Manifest) -> Result<(), RecordingError> {
    if m.format != FORMAT_NAME {
        return Err(RecordingError::field(
            path,
            "format",
            format!("{:?}", m.format),
            "must be \"relume-recording\"",
        ));
    }
    if m.version != FORMAT_VERSION {
        return Err(RecordingError::UnsupportedVersion {
            path: path.to_path_buf(),
            found: m.version,
            supported: FORMAT_VERSION,
        });
    }
    if m.width == 0 || m.width > 65536 {
        return Err(RecordingError::field(path, "width", m.width, "1..=65536"));
    }
    if m.height == 0 || m.height > 65536 {
        return Err(RecordingError::field(path, "height", m.height, "1..=65536"));
    }
    if !(m.fps.is_finite() && m.fps > 0.0) {
        return Err(RecordingError::field(
            path,
            "fps",
            m.fps,
            "a positive number",
        ));
    }
    if m.conditions.is_empty() {
        return Err(RecordingError::field(
            path,
            "conditions",
            "[]",
            "at least one condition",
        ));
    }
    for (i, c) in m.conditions.iter().enumerate() {
        if c.name.is_empty() || m.conditions[..i].iter().any(|o| o.name == c.name) {
            return Err(RecordingError::field(
                path,
                format!("conditions[{i}].name"),
                format!("{:?}", c.name),
                "a non-empty name, unique among the conditions",
            ));
        }
    }
    if let Some(t) = m.tracking_period {
        let n = m.conditions.len() as u32;
        if t < 2 || (t - 1) % n > 0 {
            return Err(RecordingError::field(
                path,
                "tracking_period",
                t,
                &format!(
                    "T with T-1 a positive multiple of the {n} conditions (e.g. {})",
                    n + 1
                ),
            ));
        }
    }
    if let Some(f) = &m.fast_file {
        if f != FAST_FILE {
            return Err(RecordingError::field(
                path,
                "fast_file",
                format!("{f:?}"),
                "\"frames.rlf\" or null",
            ));
        }
    }
    Ok(())
}

/// Checks the manifest (not the frame files) and returns nothing or the first problem.
pub fn validate_manifest(path: &Path, m: &Manifest) -> Result<(), RecordingError> {
    check_meta(path, m)?;
    let n = m.conditions.len();
    let unlabelled = m
        .frames
        .first()
        .is_some_and(|f| f.condition == Label::Unknown);
    // Schedule phase: the cycle offset of frame index 0 once known.
    let mut phase: Option<u64> = None;
    let period = m.tracking_period.map_or(n as u64, |t| t as u64);
    for (pos, f) in m.frames.iter().enumerate() {
        let expected = m.frames[0].index + pos as u64;
        if f.index > expected {
            return Err(RecordingError::SkippedIndex {
                path: path.to_path_buf(),
                position: pos,
                expected,
                found: f.index,
            });
        }
        if f.index < expected {
            return Err(RecordingError::DuplicateIndex {
                path: path.to_path_buf(),
                position: pos,
                expected,
                found: f.index,
            });
        }
        if !f.timestamp.is_finite() || (pos > 0 && f.timestamp <= m.frames[pos - 1].timestamp) {
            return Err(RecordingError::field(
                path,
                format!("frames[{pos}].timestamp"),
                f.timestamp,
                "finite and greater than the previous frame's",
            ));
        }
        if let Some(file) = &f.file {
            if *file != exr_file_name(f.index) {
                return Err(RecordingError::field(
                    path,
                    format!("frames[{pos}].file"),
                    format!("{file:?}"),
                    &format!(
                        "{:?} (frame.%06d.exr of the index) or null",
                        exr_file_name(f.index)
                    ),
                ));
            }
        } else if m.fast_file.is_none() {
            return Err(RecordingError::field(
                path,
                format!("frames[{pos}].file"),
                "null",
                "a file name, since the recording has no fast_file",
            ));
        }
        match f.condition {
            Label::Unknown if unlabelled => continue,
            Label::Unknown => {
                return Err(RecordingError::field(
                    path,
                    format!("frames[{pos}].condition"),
                    "null",
                    "a label, since the first frame is labelled (label all frames or none)",
                ))
            }
            _ if unlabelled => {
                return Err(RecordingError::field(
                    path,
                    format!("frames[{pos}].condition"),
                    f.condition,
                    "null, since the first frame is unlabelled (label all frames or none)",
                ))
            }
            Label::Condition(c) if c as usize >= n => {
                return Err(RecordingError::UnknownCondition {
                    path: path.to_path_buf(),
                    frame: f.index,
                    condition: c,
                    count: n,
                })
            }
            Label::Tracking if m.tracking_period.is_none() => {
                return Err(RecordingError::field(
                    path,
                    format!("frames[{pos}].condition"),
                    "\"tracking\"",
                    "a condition index, since tracking_period is null",
                ))
            }
            _ => {}
        }
        let offset_of = |label: Label| -> Option<u64> {
            match (label, m.tracking_period) {
                (Label::Tracking, _) => Some(0),
                (Label::Condition(c), Some(_)) if period == n as u64 + 1 => Some(c as u64 + 1),
                (Label::Condition(c), None) => Some(c as u64),
                // T-1 = k*N with k > 1: a condition alone does not fix the offset.
                _ => None,
            }
        };
        match phase {
            None => {
                if let Some(o) = offset_of(f.condition) {
                    phase = Some((f.index % period + period - o % period) % period);
                } else if pos > 0 {
                    // Before the first tracking frame with T-1 = k*N: check the order only.
                    if let (Label::Condition(prev), Label::Condition(c)) =
                        (m.frames[pos - 1].condition, f.condition)
                    {
                        let want = Label::Condition((prev + 1) % n as u32);
                        if want != f.condition {
                            return Err(RecordingError::ScheduleViolation {
                                path: path.to_path_buf(),
                                frame: f.index,
                                expected: want,
                                found: Label::Condition(c),
                            });
                        }
                    }
                }
            }
            Some(ph) => {
                let offset = (f.index + period - ph) % period;
                let want = schedule_label(offset, n, m.tracking_period);
                if want != f.condition {
                    return Err(RecordingError::ScheduleViolation {
                        path: path.to_path_buf(),
                        frame: f.index,
                        expected: want,
                        found: f.condition,
                    });
                }
            }
        }
    }
    Ok(())
}

/// Writes a recording directory. Frames must be pushed in index order, one after another.
pub struct RecordingWriter {
    dir: PathBuf,
    manifest: Manifest,
    fast: Option<BufWriter<File>>,
    scratch: Vec<f16>,
    write_exr: bool,
    finished: bool,
}

impl RecordingWriter {
    /// Creates `dir` (if needed) and starts a recording there. Fails if `dir` already holds a
    /// `manifest.json`.
    pub fn create(dir: impl AsRef<Path>, meta: RecordingMeta) -> Result<Self, RecordingError> {
        let dir = dir.as_ref().to_path_buf();
        let mpath = dir.join(MANIFEST_FILE);
        let manifest = Manifest {
            format: FORMAT_NAME.into(),
            version: FORMAT_VERSION,
            width: meta.width,
            height: meta.height,
            fps: meta.fps,
            conditions: meta
                .conditions
                .iter()
                .map(|n| ConditionInfo { name: n.clone() })
                .collect(),
            tracking_period: meta.tracking_period,
            fast_file: meta.write_fast.then(|| FAST_FILE.to_string()),
            frames: Vec::new(),
        };
        check_meta(&mpath, &manifest)?;
        if !meta.write_exr && !meta.write_fast {
            return Err(RecordingError::field(
                &mpath,
                "write_exr/write_fast",
                "false/false",
                "at least one of them true",
            ));
        }
        std::fs::create_dir_all(&dir).map_err(RecordingError::io(&dir))?;
        if mpath.exists() {
            return Err(RecordingError::Io {
                path: mpath,
                source: io::Error::new(
                    io::ErrorKind::AlreadyExists,
                    "a recording is already there; choose an empty directory",
                ),
            });
        }
        let fast = if meta.write_fast {
            let fpath = dir.join(FAST_FILE);
            let mut w = BufWriter::with_capacity(
                1 << 20,
                File::create(&fpath).map_err(RecordingError::io(&fpath))?,
            );
            w.write_all(&fast_header(meta.width, meta.height, 0, meta.fps))
                .map_err(RecordingError::io(&fpath))?;
            Some(w)
        } else {
            None
        };
        Ok(Self {
            dir,
            manifest,
            fast,
            scratch: Vec::new(),
            write_exr: meta.write_exr,
            finished: false,
        })
    }

    /// The directory being written.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Number of frames pushed so far.
    pub fn len(&self) -> usize {
        self.manifest.frames.len()
    }

    /// Whether no frame was pushed yet.
    pub fn is_empty(&self) -> bool {
        self.manifest.frames.is_empty()
    }

    /// Appends one frame. Its index must be the previous one plus 1, its timestamp larger, its
    /// size the recording's and its label valid.
    pub fn push<T: Sample>(
        &mut self,
        meta: &FrameMeta,
        image: &Image<T>,
    ) -> Result<(), RecordingError> {
        let (w, h) = (self.manifest.width as usize, self.manifest.height as usize);
        let file = exr_file_name(meta.index);
        let fpath = self.dir.join(&file);
        if (image.width(), image.height()) != (w, h) {
            return Err(RecordingError::SizeMismatch {
                path: fpath,
                frame: meta.index,
                expected: (w, h),
                found: (image.width(), image.height()),
            });
        }
        self.manifest.frames.push(ManifestFrame {
            index: meta.index,
            timestamp: meta.timestamp,
            condition: meta.label,
            file: self.write_exr.then(|| file.clone()),
        });
        let mpath = self.dir.join(MANIFEST_FILE);
        // Validate incrementally: only the new entry can be wrong.
        let check = {
            let start = self
                .manifest
                .frames
                .len()
                .saturating_sub(2 + 2 * self.period());
            let tail = Manifest {
                frames: self.manifest.frames[start..].to_vec(),
                ..self.manifest_head()
            };
            validate_manifest(&mpath, &tail)
        };
        if let Err(e) = check {
            self.manifest.frames.pop();
            return Err(e);
        }
        // Planar f16 samples.
        self.scratch.resize(w * h * 3, f16::ZERO);
        if image.layout() == Layout::Planar {
            for (d, s) in self.scratch.iter_mut().zip(image.data()) {
                *d = f16::from_f32(s.to_f32());
            }
        } else {
            for (i, px) in image.data().chunks_exact(3).enumerate() {
                for (c, v) in px.iter().enumerate() {
                    self.scratch[c * w * h + i] = f16::from_f32(v.to_f32());
                }
            }
        }
        if self.write_exr {
            write_exr_frame(&fpath, meta.index, w, h, &self.scratch, self.manifest.fps)?;
        }
        if let Some(fw) = &mut self.fast {
            let fast_path = self.dir.join(FAST_FILE);
            let rec = record_header(meta);
            fw.write_all(&rec)
                .and_then(|_| fw.write_all(&f16_bytes(&self.scratch)))
                .map_err(RecordingError::io(&fast_path))?;
        }
        Ok(())
    }

    fn period(&self) -> usize {
        self.manifest
            .tracking_period
            .map_or(self.manifest.conditions.len(), |t| t as usize)
    }

    fn manifest_head(&self) -> Manifest {
        Manifest {
            frames: Vec::new(),
            ..self.manifest.clone_head()
        }
    }

    /// Finishes the fast file's header and writes `manifest.json` (atomically). Returns the
    /// manifest written.
    pub fn finish(mut self) -> Result<Manifest, RecordingError> {
        self.finish_inner()?;
        let head = self.manifest.clone_head();
        Ok(std::mem::replace(&mut self.manifest, head))
    }

    fn finish_inner(&mut self) -> Result<(), RecordingError> {
        if self.finished {
            return Ok(());
        }
        self.finished = true;
        if let Some(mut fw) = self.fast.take() {
            let fast_path = self.dir.join(FAST_FILE);
            (|| {
                fw.flush()?;
                let mut f = fw.into_inner().map_err(|e| e.into_error())?;
                f.seek(SeekFrom::Start(0))?;
                f.write_all(&fast_header(
                    self.manifest.width,
                    self.manifest.height,
                    self.manifest.frames.len() as u64,
                    self.manifest.fps,
                ))?;
                f.flush()
            })()
            .map_err(RecordingError::io(&fast_path))?;
        }
        let mpath = self.dir.join(MANIFEST_FILE);
        let json = serde_json::to_vec_pretty(&self.manifest).map_err(|e| {
            RecordingError::ManifestParse {
                path: mpath.clone(),
                source: e,
            }
        })?;
        write_atomic(&mpath, |w| w.write_all(&json)).map_err(RecordingError::io(&mpath))
    }
}

impl Manifest {
    fn clone_head(&self) -> Manifest {
        Manifest {
            format: self.format.clone(),
            version: self.version,
            width: self.width,
            height: self.height,
            fps: self.fps,
            conditions: self.conditions.clone(),
            tracking_period: self.tracking_period,
            fast_file: self.fast_file.clone(),
            frames: Vec::new(),
        }
    }
}

fn fast_header(width: u32, height: u32, count: u64, fps: f64) -> [u8; FAST_HEADER_SIZE] {
    let mut h = [0u8; FAST_HEADER_SIZE];
    h[0..8].copy_from_slice(FAST_MAGIC);
    h[8..12].copy_from_slice(&1u32.to_le_bytes());
    h[12..16].copy_from_slice(&(FAST_HEADER_SIZE as u32).to_le_bytes());
    h[16..20].copy_from_slice(&width.to_le_bytes());
    h[20..24].copy_from_slice(&height.to_le_bytes());
    h[24..28].copy_from_slice(&3u32.to_le_bytes());
    h[28..32].copy_from_slice(&(FAST_RECORD_HEADER_SIZE as u32).to_le_bytes());
    h[32..40].copy_from_slice(&count.to_le_bytes());
    h[40..48].copy_from_slice(&fps.to_le_bytes());
    h
}

fn label_code(l: Label) -> i64 {
    match l {
        Label::Condition(c) => c as i64,
        Label::Tracking => -1,
        Label::Unknown => -2,
    }
}

fn code_label(c: i64) -> Option<Label> {
    match c {
        -1 => Some(Label::Tracking),
        -2 => Some(Label::Unknown),
        c if (0..=u32::MAX as i64).contains(&c) => Some(Label::Condition(c as u32)),
        _ => None,
    }
}

fn record_header(m: &FrameMeta) -> [u8; FAST_RECORD_HEADER_SIZE] {
    let mut r = [0u8; FAST_RECORD_HEADER_SIZE];
    r[0..8].copy_from_slice(&m.index.to_le_bytes());
    r[8..16].copy_from_slice(&m.timestamp.to_le_bytes());
    r[16..24].copy_from_slice(&label_code(m.label).to_le_bytes());
    r
}

fn f16_bytes(s: &[f16]) -> std::borrow::Cow<'_, [u8]> {
    if cfg!(target_endian = "little") {
        std::borrow::Cow::Borrowed(bytemuck::cast_slice(s))
    } else {
        std::borrow::Cow::Owned(s.iter().flat_map(|v| v.to_le_bytes()).collect())
    }
}

fn u64_at(b: &[u8], o: usize) -> u64 {
    u64::from_le_bytes(b[o..o + 8].try_into().expect("8 bytes"))
}
fn u32_at(b: &[u8], o: usize) -> u32 {
    u32::from_le_bytes(b[o..o + 4].try_into().expect("4 bytes"))
}

/// Writes planar f16 samples as a half RGB EXR (ZIP, scan lines), atomically.
fn write_exr_frame(
    path: &Path,
    index: u64,
    w: usize,
    h: usize,
    planar: &[f16],
    fps: f64,
) -> Result<(), RecordingError> {
    use exr::prelude::*;
    let n = w * h;
    let pixels = SpecificChannels::rgb(|p: Vec2<usize>| {
        let i = p.y() * w + p.x();
        (planar[i], planar[n + i], planar[2 * n + i])
    });
    let attrs = LayerAttributes {
        frames_per_second: Some(fps_rational(fps)),
        ..Default::default()
    };
    let layer = Layer::new((w, h), attrs, Encoding::SMALL_LOSSLESS, pixels);
    let image = exr::image::Image::from_layer(layer);
    let exr_err = |source| RecordingError::Exr {
        path: path.to_path_buf(),
        frame: index,
        source,
    };
    write_atomic(path, |f| image.write().to_buffered(f).map_err(exr_err))
}

impl From<io::Error> for RecordingError {
    fn from(source: io::Error) -> Self {
        RecordingError::Io {
            path: PathBuf::new(),
            source,
        }
    }
}

/// A frame rate as the EXR `framesPerSecond` rational (exact for integer and NTSC-style rates).
pub fn fps_rational(fps: f64) -> (i32, u32) {
    for den in [1u32, 1001, 1000] {
        let num = fps * den as f64;
        if (num - num.round()).abs() < 1e-6 * den as f64 {
            return (num.round() as i32, den);
        }
    }
    ((fps * 1000.0).round() as i32, 1000)
}

/// Reads a half RGB EXR into a planar frame from `pool`.
pub fn read_exr_frame(
    path: &Path,
    index: u64,
    pool: &BufferPool<f16>,
) -> Result<Frame, RecordingError> {
    use exr::prelude::*;
    let exr_err = |source| RecordingError::Exr {
        path: path.to_path_buf(),
        frame: index,
        source,
    };
    let image = read()
        .no_deep_data()
        .largest_resolution_level()
        .rgb_channels(
            |size, _| pool.take(size.width(), size.height(), Layout::Planar),
            |img: &mut Frame, p: Vec2<usize>, (r, g, b): (f16, f16, f16)| {
                let n = img.pixels();
                let i = p.y() * img.width() + p.x();
                let d = img.data_mut();
                d[i] = r;
                d[n + i] = g;
                d[2 * n + i] = b;
            },
        )
        .first_valid_layer()
        .all_attributes()
        .from_file(path)
        .map_err(exr_err)?;
    Ok(image.layer_data.channel_data.pixels)
}

/// Which stored form replay reads frames from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ReplayForm {
    /// The fast file if the recording has one, else the EXRs.
    #[default]
    Auto,
    /// The fast-replay file (error if absent).
    Fast,
    /// The EXR files (error if a frame has none).
    Exr,
}

/// An opened, validated recording.
pub struct Recording {
    dir: PathBuf,
    manifest: Manifest,
    fast: Option<memmap2::Mmap>,
}

impl std::fmt::Debug for Recording {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Recording")
            .field("dir", &self.dir)
            .field("frames", &self.manifest.frames.len())
            .field("fast", &self.fast.is_some())
            .finish()
    }
}

impl Recording {
    /// Opens `dir`, parses and validates `manifest.json`, checks that every EXR exists and has
    /// the manifest's size (header only), and maps the fast file and checks it against the
    /// manifest.
    pub fn open(dir: impl AsRef<Path>) -> Result<Self, RecordingError> {
        let dir = dir.as_ref().to_path_buf();
        let mpath = dir.join(MANIFEST_FILE);
        let text = std::fs::read(&mpath).map_err(RecordingError::io(&mpath))?;
        let manifest: Manifest =
            serde_json::from_slice(&text).map_err(|source| RecordingError::ManifestParse {
                path: mpath.clone(),
                source,
            })?;
        validate_manifest(&mpath, &manifest)?;
        let (w, h) = (manifest.width as usize, manifest.height as usize);
        for f in &manifest.frames {
            if let Some(file) = &f.file {
                let p = dir.join(file);
                let meta = exr::meta::MetaData::read_from_file(&p, false).map_err(|e| match e {
                    exr::error::Error::Io(source) => RecordingError::Io {
                        path: p.clone(),
                        source,
                    },
                    source => RecordingError::Exr {
                        path: p.clone(),
                        frame: f.index,
                        source,
                    },
                })?;
                let size = meta
                    .headers
                    .first()
                    .map(|hd| (hd.layer_size.width(), hd.layer_size.height()))
                    .unwrap_or((0, 0));
                if size != (w, h) {
                    return Err(RecordingError::SizeMismatch {
                        path: p,
                        frame: f.index,
                        expected: (w, h),
                        found: size,
                    });
                }
            }
        }
        let fast = match &manifest.fast_file {
            None => None,
            Some(name) => {
                let p = dir.join(name);
                let file = File::open(&p).map_err(RecordingError::io(&p))?;
                // SAFETY: the file is opened read-only; a recording is not modified while it is
                // replayed (documented in RECORDING.md). All access goes through bounds checks.
                let map = unsafe { memmap2::Mmap::map(&file) }.map_err(RecordingError::io(&p))?;
                check_fast(&p, &map, &manifest)?;
                Some(map)
            }
        };
        Ok(Self {
            dir,
            manifest,
            fast,
        })
    }

    /// The recording directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }
    /// The validated manifest.
    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }
    /// Number of frames.
    pub fn len(&self) -> usize {
        self.manifest.frames.len()
    }
    /// Whether the recording has no frames.
    pub fn is_empty(&self) -> bool {
        self.manifest.frames.is_empty()
    }
    /// Whether the fast-replay file is present.
    pub fn has_fast(&self) -> bool {
        self.fast.is_some()
    }

    /// Metadata of the frame at `position` (0-based within the recording).
    pub fn frame_meta(&self, position: usize) -> Option<FrameMeta> {
        self.manifest.frames.get(position).map(ManifestFrame::meta)
    }

    /// The raw planar f16 samples of the frame at `position`, straight from the mapped fast file
    /// (no copy). `None` without a fast file.
    pub fn fast_samples(&self, position: usize) -> Option<&[u8]> {
        let map = self.fast.as_ref()?;
        let px = self.manifest.width as usize * self.manifest.height as usize * 3;
        let stride = FAST_RECORD_HEADER_SIZE + px * 2;
        let start = FAST_HEADER_SIZE + position * stride + FAST_RECORD_HEADER_SIZE;
        map.get(start..start + px * 2)
    }

    /// Reads the frame at `position` into a planar buffer from `pool`.
    pub fn read_frame(
        &self,
        position: usize,
        form: ReplayForm,
        pool: &BufferPool<f16>,
    ) -> Result<(FrameMeta, Frame), RecordingError> {
        let entry =
            self.manifest
                .frames
                .get(position)
                .ok_or_else(|| RecordingError::NoSuchFrame {
                    path: self.dir.clone(),
                    position,
                    count: self.manifest.frames.len(),
                })?;
        let use_fast = match form {
            ReplayForm::Auto => self.fast.is_some(),
            ReplayForm::Fast => true,
            ReplayForm::Exr => false,
        };
        let (w, h) = (self.manifest.width as usize, self.manifest.height as usize);
        if use_fast {
            let bytes = self
                .fast_samples(position)
                .ok_or_else(|| RecordingError::FastFile {
                    path: self.dir.join(FAST_FILE),
                    what: "the recording has no fast-replay file (fast_file is null)".into(),
                })?;
            let mut img = pool.take(w, h, Layout::Planar);
            let dst = img.data_mut();
            if cfg!(target_endian = "little") {
                bytemuck::cast_slice_mut::<f16, u8>(dst).copy_from_slice(bytes);
            } else {
                for (d, b) in dst.iter_mut().zip(bytes.chunks_exact(2)) {
                    *d = f16::from_le_bytes([b[0], b[1]]);
                }
            }
            Ok((entry.meta(), img))
        } else {
            let file = entry
                .file
                .as_ref()
                .ok_or_else(|| RecordingError::InvalidField {
                    path: self.dir.join(MANIFEST_FILE),
                    field: format!("frames[{position}].file"),
                    value: "null".into(),
                    expected: "an EXR file name to replay from EXR".into(),
                })?;
            let p = self.dir.join(file);
            let img = read_exr_frame(&p, entry.index, pool)?;
            if (img.width(), img.height()) != (w, h) {
                return Err(RecordingError::SizeMismatch {
                    path: p,
                    frame: entry.index,
                    expected: (w, h),
                    found: (img.width(), img.height()),
                });
            }
            Ok((entry.meta(), img))
        }
    }
}

fn check_fast(path: &Path, map: &[u8], m: &Manifest) -> Result<(), RecordingError> {
    let bad = |what: String| RecordingError::FastFile {
        path: path.to_path_buf(),
        what,
    };
    if map.len() < FAST_HEADER_SIZE || &map[0..8] != FAST_MAGIC {
        return Err(bad(
            "not a relume fast-replay file (magic RLMFAST1 missing)".into(),
        ));
    }
    let fields = [
        ("version", u32_at(map, 8), 1),
        ("header size", u32_at(map, 12), FAST_HEADER_SIZE as u32),
        ("width", u32_at(map, 16), m.width),
        ("height", u32_at(map, 20), m.height),
        ("channels", u32_at(map, 24), 3),
        (
            "record header size",
            u32_at(map, 28),
            FAST_RECORD_HEADER_SIZE as u32,
        ),
    ];
    for (name, found, want) in fields {
        if found != want {
            return Err(bad(format!(
                "header field `{name}` is {found}, expected {want} (manifest / format)"
            )));
        }
    }
    let count = u64_at(map, 32);
    if count != m.frames.len() as u64 {
        return Err(bad(format!(
            "header frame count is {count}, the manifest lists {} frames{}",
            m.frames.len(),
            if count == 0 {
                " (the writer was not finished?)"
            } else {
                ""
            }
        )));
    }
    let stride = FAST_RECORD_HEADER_SIZE + m.width as usize * m.height as usize * 6;
    let want_len = FAST_HEADER_SIZE + stride * m.frames.len();
    if map.len() != want_len {
        return Err(bad(format!(
            "file is {} bytes, expected {want_len} for {} frames of {}x{}",
            map.len(),
            m.frames.len(),
            m.width,
            m.height
        )));
    }
    for (k, f) in m.frames.iter().enumerate() {
        let o = FAST_HEADER_SIZE + k * stride;
        let index = u64_at(map, o);
        let ts = f64::from_le_bytes(map[o + 8..o + 16].try_into().expect("8 bytes"));
        let label = code_label(u64_at(map, o + 16) as i64);
        if index != f.index || ts != f.timestamp || label != Some(f.condition) {
            return Err(bad(format!(
                "frame record {k} says index {index}, timestamp {ts}, label {label:?}; the \
                 manifest says frame {}, {}, {}",
                f.index, f.timestamp, f.condition
            )));
        }
    }
    Ok(())
}
