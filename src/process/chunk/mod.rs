//! Chunked, deterministic runs of one recording across machines: `relume plan` computes
//! a plan once ([`make_plan`]), `relume process --plan P --chunk i` runs one chunk of it
//! ([`run_chunk`]), `relume plan --verify P` checks the merged result ([`verify_plan`]).
//!
//! A plan directory holds:
//!
//! * `plan.json` ([`PlanFile`]): the run file's digest, the whole sequence's step and frame counts
//!   (from one demux of every frame: the phase lock over the whole sequence), and K chunk
//!   descriptions ([`ChunkDesc`]): the output steps `[start, end)`, the recording positions the
//!   chunk reads (warm-up before its first frame, a tail after its last), and how the chunk's own
//!   step numbers map to the sequence's. Every chunk is dry-run at plan time and its steps compared
//!   with the whole sequence's, so a chunk that would number or assemble a step differently is
//!   given more warm-up before the plan is written.
//! * `track.bin`: every grid point of the weight track, computed once over the whole sequence
//!   (the smoother sees every step), as little-endian f64 bit patterns ([`track_io`]); chunks read
//!   it and never refit.
//! * `chunk-i.json` ([`ChunkRecord`]), written by chunk i: what it wrote and its accounting.
//!
//! The same inputs give the same bytes: nothing in a plan depends on the clock, the machine or
//! thread scheduling.

mod make;
mod run;
pub mod track_io;
mod verify;

pub use make::{make_plan, PlanOptions};
pub use run::run_chunk;
pub use verify::{verify_plan, Verification};

use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Version of the plan files' layout.
pub const PLAN_FORMAT: u32 = 1;

/// Errors of plan files.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PlanError {
    /// A plan file cannot be read or written.
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A plan file is not what this version writes.
    #[error("{}: {message}", path.display())]
    Invalid { path: PathBuf, message: String },
}

/// FNV-1a, 64 bits, as 16 hex digits: the plan's integrity digest of files it depends on (a
/// changed run file, a truncated track), not a cryptographic hash.
#[must_use]
pub fn digest(bytes: &[u8]) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    format!("{h:016x}")
}

/// An f64 as its bit pattern in hex (exact, and the same text on every machine).
#[must_use]
pub fn f64_hex(x: f64) -> String {
    format!("{:016x}", x.to_bits())
}

/// The f64 of [`f64_hex`].
#[must_use]
pub fn hex_f64(s: &str) -> Option<f64> {
    u64::from_str_radix(s, 16).ok().map(f64::from_bits)
}

/// `plan.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlanFile {
    pub format: u32,
    /// The run file, as given to `relume plan`.
    pub run: PathBuf,
    /// [`digest`] of the run file's bytes (a chunk refuses a different run file).
    pub run_digest: String,
    /// `[output] sink` (after overrides): where every chunk writes.
    pub sink: String,
    /// The EXR sequence's directory and file-name prefix.
    pub sink_dir: PathBuf,
    pub sink_name: String,
    /// Frames in the recording.
    pub recording_frames: u64,
    /// The whole sequence's accounting (one demux of every frame).
    pub totals: Totals,
    /// Steps the demuxer skips (no file is written for them).
    pub skipped_steps: Vec<u64>,
    pub track: TrackHeader,
    pub chunks: Vec<ChunkDesc>,
}

/// The whole sequence's counts, the same a single `relume process` run reports.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Totals {
    pub input_frames: u64,
    pub used_frames: u64,
    pub dropped_frames: u64,
    pub rejected_frames: u64,
    pub time_steps: u64,
    /// Steps with a basis set (one file each).
    pub emitted_steps: u64,
    pub skipped_steps: u64,
}

/// Where the weight track is and what it holds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrackHeader {
    pub file: String,
    pub digest: String,
    pub points: u64,
    /// First grid point and spacing, seconds ([`f64_hex`]).
    pub t0: String,
    pub dt: String,
}

/// One chunk: output steps `steps[0]..steps[1]`, read from recording positions
/// `frames[0]..frames[1]`.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ChunkDesc {
    pub index: usize,
    pub steps: [u64; 2],
    pub frames: [u64; 2],
    /// Frames read before the first frame the chunk's steps use (demuxer warm-up: phase lock,
    /// the sliding window), and after the last (phase confirmation).
    pub warmup: u64,
    pub tail: u64,
    /// The sequence's step number of the chunk's own step 0 (its demuxer numbers from 0).
    pub step_offset: i64,
    /// Steps the chunk's demuxer numbers (the ones outside `steps` are not relit).
    pub local_steps: u64,
    /// The positions this chunk accounts for: the chunks' `owned` ranges partition the recording.
    pub owned: [u64; 2],
    /// Steps of `steps` the demuxer skips.
    pub skipped: u64,
}

/// How a chunk run ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ChunkStatus {
    /// Every step of the range is written (now or by an earlier run) or skipped by the demuxer.
    Complete,
    /// Stopped (SIGTERM, e.g. `scancel`) before the range was complete.
    Stopped,
    /// An error; see `error`.
    Failed,
}

/// `chunk-i.json`: what chunk i did.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ChunkRecord {
    pub format: u32,
    pub chunk: usize,
    /// [`digest`] of the `plan.json` the chunk ran (a record of another plan is stale).
    pub plan_digest: String,
    pub status: ChunkStatus,
    pub error: Option<String>,
    pub steps: ChunkSteps,
    pub frames: ChunkFrames,
}

/// A chunk's steps: `time_steps = written + resumed + skipped` when complete.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ChunkSteps {
    pub range: [u64; 2],
    pub time_steps: u64,
    /// Written by this run.
    pub written: u64,
    /// Present and verified from an earlier run, so skipped.
    pub resumed: u64,
    /// Skipped by the demuxer (as in a single run).
    pub skipped: u64,
    /// Warm-up and tail steps the chunk's demuxer made, outside its range (not relit).
    pub outside: u64,
}

/// A chunk's frames: the positions it owns, and its own run's `input = used + dropped + rejected`
/// (over every frame it read, warm-up and tail included).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ChunkFrames {
    pub owned: [u64; 2],
    pub read: u64,
    pub used: u64,
    pub dropped: u64,
    pub rejected: u64,
}

/// `PLAN/plan.json`.
#[must_use]
pub fn plan_path(dir: &Path) -> PathBuf {
    dir.join("plan.json")
}

/// `PLAN/chunk-i.json`.
#[must_use]
pub fn record_path(dir: &Path, i: usize) -> PathBuf {
    dir.join(format!("chunk-{i}.json"))
}

/// Reads `plan.json` and its digest.
///
/// # Errors
/// A missing, unreadable or invalid file.
pub fn load_plan(dir: &Path) -> Result<(PlanFile, String), PlanError> {
    let path = plan_path(dir);
    let bytes = std::fs::read(&path).map_err(|source| PlanError::Io {
        path: path.clone(),
        source,
    })?;
    let plan: PlanFile = serde_json::from_slice(&bytes).map_err(|e| PlanError::Invalid {
        path: path.clone(),
        message: e.to_string(),
    })?;
    if plan.format != PLAN_FORMAT {
        return Err(PlanError::Invalid {
            path,
            message: format!(
                "plan format {}, this relume reads {PLAN_FORMAT}",
                plan.format
            ),
        });
    }
    Ok((plan, digest(&bytes)))
}

/// Writes `bytes` to `path` atomically (a temporary file beside it, then a rename), so a reader
/// sees the old file or the new one, never a part.
///
/// # Errors
/// I/O.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), PlanError> {
    let err = |source| PlanError::Io {
        path: path.to_path_buf(),
        source,
    };
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(format!(".tmp{}", std::process::id()));
    let tmp = PathBuf::from(tmp);
    std::fs::write(&tmp, bytes).map_err(err)?;
    std::fs::rename(&tmp, path).map_err(err)
}

/// Pretty JSON with a final newline.
pub(crate) fn to_json<T: Serialize>(v: &T) -> Vec<u8> {
    let mut b = serde_json::to_vec_pretty(v).expect("plan types serialise");
    b.push(b'\n');
    b
}
