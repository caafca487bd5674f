//! The manifest (`manifest.json`): its serde types and its validation (format, sizes, conditions,
//! index and timestamp order, file names, labels and the lighting schedule), every error naming
//! the file, the frame and the field.

use super::{
    exr_file_name, schedule_label, RecordingError, FAST_FILE, FORMAT_NAME, FORMAT_VERSION,
};
use crate::frame::{FrameMeta, Label};
use serde::{Deserialize, Serialize};
use std::path::Path;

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

pub(super) fn check_meta(path: &Path, m: &Manifest) -> Result<(), RecordingError> {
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
    let unlabelled = m
        .frames
        .first()
        .is_some_and(|f| f.condition == Label::Unknown);
    // Schedule phase: the cycle offset of frame index 0 once known.
    let mut phase: Option<u64> = None;
    for (pos, f) in m.frames.iter().enumerate() {
        check_order_and_file(path, m, pos, f)?;
        check_label(path, m, pos, f, unlabelled)?;
        if !unlabelled {
            check_schedule(path, m, pos, f, &mut phase)?;
        }
    }
    Ok(())
}

/// Index counts up by 1, timestamps increase, the file is the index's (or null with a fast file).
fn check_order_and_file(
    path: &Path,
    m: &Manifest,
    pos: usize,
    f: &ManifestFrame,
) -> Result<(), RecordingError> {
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
    Ok(())
}

/// The label fits the manifest: all frames labelled or none, conditions in range, tracking only
/// with a tracking period.
fn check_label(
    path: &Path,
    m: &Manifest,
    pos: usize,
    f: &ManifestFrame,
    unlabelled: bool,
) -> Result<(), RecordingError> {
    let n = m.conditions.len();
    match f.condition {
        Label::Unknown if unlabelled => {}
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
    Ok(())
}

/// The label is the one the schedule gives the frame (once the phase is known from a frame that
/// fixes it).
fn check_schedule(
    path: &Path,
    m: &Manifest,
    pos: usize,
    f: &ManifestFrame,
    phase: &mut Option<u64>,
) -> Result<(), RecordingError> {
    let n = m.conditions.len();
    let period = m.tracking_period.map_or(n as u64, |t| t as u64);
    let offset_of = |label: Label| -> Option<u64> {
        match (label, m.tracking_period) {
            (Label::Tracking, _) => Some(0),
            (Label::Condition(c), Some(_)) if period == n as u64 + 1 => Some(c as u64 + 1),
            (Label::Condition(c), None) => Some(c as u64),
            // T-1 = k*N with k > 1: a condition alone does not fix the offset.
            _ => None,
        }
    };
    match *phase {
        None => {
            if let Some(o) = offset_of(f.condition) {
                *phase = Some((f.index % period + period - o % period) % period);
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
    Ok(())
}

impl Manifest {
    pub(super) fn clone_head(&self) -> Manifest {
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
