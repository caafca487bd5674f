//! Demultiplexing: a stream of frames → one basis set (N frames, one per condition) per time step.
//!
//! Three layers, each owning one decision:
//!
//! 1. **Order check** ([`Demuxer::push`]): duplicates (an index seen before) are rejected; a frame
//!    whose index is lower than the newest is *late*; an index jump, or a timestamp jump larger
//!    than the indices explain, is a *gap*.
//! 2. **Labelling** ([`PhaseSource`]): `Labels` trusts the source (a recording's manifest). For an
//!    unlabelled source, a phase lock finds the schedule's phase from the frames' mean luminance:
//!    `Tracking` looks for the brightest frame every T frames, `Signature` correlates with the
//!    expected per-slot brightness. Frames are released to the assembler only once their phase is
//!    confirmed on both sides (a tracking frame after them that is where the lock says, or a cycle
//!    whose brightness still matches the signature). A gap, or a frame that contradicts the lock,
//!    drops the lock; the demuxer then re-locks on the frames that follow. Where indices are
//!    frame-grid positions ([`DemuxConfig::indices_are_positions`]) a gap keeps the lock. Frames that cannot be
//!    labelled are rejected and counted, never guessed.
//! 3. **Assembly** ([`DemuxMode`]): `Block` makes one step from each cycle (frames `0..N-1` of the
//!    same cycle, identified by `index - condition`); `Sliding` makes one step per new frame from the
//!    newest frame of every condition within the last cycle. A condition missing from the cycle is
//!    handled by the named [`GapPolicy`]: `SkipStep` skips the step, `ReuseLast` fills in the
//!    condition's previous frame (flagged in [`BasisSet::reused`]) if it is at most
//!    `max_reuse_cycles` cycles old. Frames of different cycles are never mixed silently.
//!
//! Every decision is counted in [`DemuxStats`] and logged with `tracing`. Every frame pushed ends
//! in exactly one bucket (see [`DemuxStats::unaccounted`]).
//!
//! Files: `config.rs` (the configuration and its validation), `lock.rs` (the phase lock),
//! `assembly.rs` (block and sliding assembly, gap policies), `stats.rs` (the counters); this file
//! holds the [`Demuxer`] itself (the order check, labelling by the source, the end of the stream)
//! and what it hands on ([`DemuxEvent`], [`BasisSet`]).

mod assembly;
mod config;
mod lock;
mod stats;

pub use config::{DemuxConfig, DemuxConfigError, DemuxMode, GapPolicy, PhaseSource};
pub use stats::DemuxStats;

use crate::frame::{FrameMeta, Label};
use crate::image::Frame;
use assembly::Assembler;
use lock::LockState;
use serde::Serialize;
use std::collections::{HashSet, VecDeque};
use std::sync::Arc;
use tracing::{debug, info, warn};

/// One time step's photographs.
#[derive(Debug, Clone)]
pub struct BasisSet {
    /// Step number, from 0, consecutive over emitted and skipped steps.
    pub step: u64,
    /// Centre of the frames used: `(earliest + latest) / 2`, seconds.
    pub timestamp: f64,
    /// One frame per condition, indexed by condition.
    pub frames: Vec<Arc<Frame>>,
    /// Capture index of each frame.
    pub indices: Vec<u64>,
    /// Capture time of each frame, seconds (motion compensation warps each to `timestamp`).
    pub timestamps: Vec<f64>,
    /// Whether `frames[c]` was carried over from an earlier cycle (`ReuseLast`).
    pub reused: Vec<bool>,
    /// Frames first used by this step (for accounting).
    pub fresh: u32,
    /// The newest tracking frame, if any (for alignment).
    pub tracking: Option<Arc<Frame>>,
    /// The newest tracking frames since the last reset, oldest first (at most
    /// [`TRACKING_HISTORY`]): consecutive pairs give the optical flow of motion compensation.
    pub tracking_frames: Vec<TrackingFrame>,
}

/// How many of the newest tracking frames a basis set carries.
pub const TRACKING_HISTORY: usize = 2;

/// A tracking frame with its place in the capture.
#[derive(Debug, Clone)]
pub struct TrackingFrame {
    /// Capture index.
    pub index: u64,
    /// Capture time, seconds.
    pub timestamp: f64,
    /// The frame.
    pub frame: Arc<Frame>,
}

/// Why a step was skipped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
pub enum SkipReason {
    /// A condition's frame was missing (`SkipStep`).
    Incomplete,
    /// A condition's newest frame was older than `max_reuse_cycles` (`ReuseLast`).
    Stale,
}

/// What the demuxer hands on.
#[derive(Debug, Clone)]
pub enum DemuxEvent {
    /// A complete basis set.
    Step(BasisSet),
    /// A step number that produces no set.
    Skipped {
        /// Step number.
        step: u64,
        /// Frames first used by this step (now dropped).
        fresh: u32,
        /// Why.
        reason: SkipReason,
    },
}

#[derive(Clone)]
struct Item {
    meta: FrameMeta,
    frame: Arc<Frame>,
    luma: f32,
    late: bool,
}

/// The demuxer. Push frames in arrival order; collect events; call `finish` at the end.
pub struct Demuxer {
    cfg: DemuxConfig,
    stats: DemuxStats,
    newest: Option<(u64, f64)>,
    seen: HashSet<u64>,
    seen_order: VecDeque<u64>,
    lock: LockState,
    asm: Assembler,
}

impl Demuxer {
    /// A demuxer for a validated configuration.
    pub fn new(cfg: DemuxConfig) -> Result<Self, DemuxConfigError> {
        cfg.validate()?;
        let lock = match cfg.phase {
            PhaseSource::Labels => LockState::Off,
            _ => LockState::Seeking(VecDeque::new()),
        };
        Ok(Self {
            asm: Assembler::new(&cfg),
            cfg,
            stats: DemuxStats::default(),
            newest: None,
            seen: HashSet::new(),
            seen_order: VecDeque::new(),
            lock,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &DemuxConfig {
        &self.cfg
    }

    /// Counts so far.
    pub fn stats(&self) -> &DemuxStats {
        &self.stats
    }

    /// Pushes one frame; appends the resulting events to `out`.
    pub fn push(&mut self, meta: FrameMeta, frame: Arc<Frame>, out: &mut Vec<DemuxEvent>) {
        self.stats.frames_in += 1;
        let i = meta.index;
        if self.seen.contains(&i) {
            self.stats.duplicates += 1;
            debug!(frame = i, "demux: duplicate frame rejected");
            return;
        }
        self.seen.insert(i);
        self.seen_order.push_back(i);
        while self.seen_order.len() > 8 * self.cfg.period() + 64 {
            if let Some(old) = self.seen_order.pop_front() {
                self.seen.remove(&old);
            }
        }
        let mut late = false;
        let mut gap = false;
        match self.newest {
            None => self.newest = Some((i, meta.timestamp)),
            Some((ni, _)) if i < ni => {
                late = true;
                // It was counted missing when the newer frame arrived; it is not.
                self.stats.missing_frames = self.stats.missing_frames.saturating_sub(1);
                debug!(frame = i, newest = ni, "demux: frame arrived out of order");
            }
            Some((ni, nt)) => {
                let di = i - ni;
                let dt = meta.timestamp - nt;
                let frame_dt = 1.0 / self.cfg.fps;
                let by_time = (dt / frame_dt).round().max(0.0) as u64;
                if (dt - di as f64 * frame_dt).abs() > 0.5 * frame_dt {
                    self.stats.timestamp_anomalies += 1;
                    debug!(frame = i, dt, "demux: timestamp disagrees with index");
                }
                if di > 1 || (self.cfg.gaps_from_timestamps && by_time > di) {
                    let missing = if self.cfg.gaps_from_timestamps {
                        (di - 1).max(by_time.saturating_sub(1))
                    } else {
                        di - 1
                    };
                    self.stats.gaps += 1;
                    self.stats.missing_frames = self.stats.missing_frames.saturating_add(missing);
                    gap = true;
                    info!(frame = i, missing, "demux: gap in the stream");
                }
                self.newest = Some((i, meta.timestamp));
            }
        }
        let item = Item {
            luma: if matches!(self.lock, LockState::Off) {
                0.0
            } else {
                frame.mean_luminance(self.cfg.luminance_stride)
            },
            meta,
            frame,
            late,
        };
        match self.lock {
            LockState::Off => {
                let label = item.meta.label;
                match label {
                    Label::Unknown => {
                        self.stats.bad_label += 1;
                        warn!(frame = i, "demux: unlabelled frame rejected; the source needs a phase lock (Tracking or Signature)");
                    }
                    Label::Condition(c) if c as usize >= self.cfg.conditions => {
                        self.stats.bad_label += 1;
                        warn!(
                            frame = i,
                            condition = c,
                            "demux: condition out of range, frame rejected"
                        );
                    }
                    Label::Tracking if self.cfg.tracking_period.is_none() => {
                        self.stats.bad_label += 1;
                        warn!(
                            frame = i,
                            "demux: tracking frame without a tracking period, rejected"
                        );
                    }
                    _ => self.asm.push(&self.cfg, &mut self.stats, item, label, out),
                }
            }
            _ => {
                if late {
                    // A lock needs frames in order.
                    self.stats.late += 1;
                    return;
                }
                if gap && !self.cfg.indices_are_positions {
                    self.lose_lock(false, out, "gap");
                }
                self.push_locking(item, out);
            }
        }
    }

    /// Ends the stream: releases held frames and closes the open step.
    pub fn finish(&mut self, out: &mut Vec<DemuxEvent>) {
        match std::mem::replace(&mut self.lock, LockState::Off) {
            LockState::Off => {}
            LockState::Seeking(w) => {
                self.stats.unlocked += w.len() as u64;
                if !w.is_empty() {
                    warn!(frames = w.len(), "demux: stream ended before a phase lock");
                }
            }
            LockState::Locked {
                origin, pending, ..
            } => {
                for it in pending {
                    let label = self.label_at(origin, it.meta.index);
                    self.asm.push(&self.cfg, &mut self.stats, it, label, out);
                }
            }
        }
        self.asm.reset(&self.cfg, &mut self.stats, out);
    }
}
