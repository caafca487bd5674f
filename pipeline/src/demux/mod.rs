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
//!    drops the lock; the demuxer then re-locks on the frames that follow. Frames that cannot be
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

use crate::frame::{FrameMeta, Label};
use crate::image::Frame;
use crate::recording::schedule_label;
use serde::Serialize;
use std::collections::{HashSet, VecDeque};
use std::sync::Arc;
use tracing::{debug, info, warn};

/// How frames become steps.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum DemuxMode {
    /// Every cycle of N frames → one step (output rate = fps / N).
    Block,
    /// Every new condition frame → one step from the newest frame of each condition.
    Sliding,
}

/// What to do when a condition's frame is missing from a step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum GapPolicy {
    /// Skip the step (counted).
    SkipStep,
    /// Use the condition's previous frame (flagged `reused`), within `max_reuse_cycles`.
    ReuseLast,
}

/// Where frame labels come from.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub enum PhaseSource {
    /// Trust `FrameMeta::label` (a recording). Unlabelled frames are rejected.
    Labels,
    /// Lock onto the schedule's all-on frames: the tracking frame and every condition that lights
    /// each LED fully (an SH budget's `Y_00`, a uniform condition). The schedule says which slots of
    /// a period are all-on (`all_on`, offsets in `0..period`); the lock is the one phase at which
    /// every frame in an all-on slot is brighter than every other frame by at least `min_ratio`
    /// (> 1). The set of all-on slots must not repeat under a shift of the period (it would
    /// leave the phase ambiguous).
    Tracking {
        /// How much brighter an all-on frame is than the brightest other frame.
        min_ratio: f32,
        /// Schedule offsets of the all-on frames (`[0]`: only the tracking frame).
        all_on: Vec<usize>,
    },
    /// Lock by correlating mean luminance with an expected per-slot brightness over one period:
    /// N entries (conditions 0..N) without tracking frames, T entries (slot 0 the tracking frame,
    /// then the conditions) with them.
    Signature {
        /// Expected relative mean luminance per slot.
        brightness: Vec<f32>,
        /// Lowest Pearson correlation accepted (0..1), e.g. 0.9.
        min_correlation: f32,
    },
}

/// Demuxer configuration; [`DemuxConfig::validate`] checks it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DemuxConfig {
    /// Number of conditions N.
    pub conditions: usize,
    /// Tracking-frame period T (T-1 a multiple of N), or `None`.
    pub tracking_period: Option<u32>,
    /// Nominal frame rate (for timestamp checks).
    pub fps: f64,
    /// Block or sliding.
    pub mode: DemuxMode,
    /// Missing-frame policy.
    pub policy: GapPolicy,
    /// Label source.
    pub phase: PhaseSource,
    /// How many cycles old a reused frame may be (`ReuseLast`), >= 1.
    pub max_reuse_cycles: u32,
    /// Luminance is averaged over every `luminance_stride`-th pixel in x and y (phase lock only).
    pub luminance_stride: usize,
    /// Whether a timestamp jump larger than the indices explain counts as a gap (it always counts
    /// as a timestamp anomaly). True for a camera with a hardware clock and for recordings; false
    /// where timestamps are taken when a frame is *written* (v4l2loopback stamps each `write()`),
    /// so a late writer would look like lost frames and break the lock.
    pub gaps_from_timestamps: bool,
}

impl DemuxConfig {
    /// A labelled-source configuration with the usual defaults (block, skip, reuse 1 cycle).
    pub fn new(conditions: usize, tracking_period: Option<u32>, fps: f64) -> Self {
        Self {
            conditions,
            tracking_period,
            fps,
            mode: DemuxMode::Block,
            policy: GapPolicy::SkipStep,
            phase: PhaseSource::Labels,
            max_reuse_cycles: 1,
            luminance_stride: 4,
            gaps_from_timestamps: true,
        }
    }

    /// Defaults for a source: its conditions, tracking period and rate; labels if it has them,
    /// else a tracking-frame lock (`min_ratio` 1.2). `None` if the source names no conditions
    /// (a camera): build the config by hand with the condition count and a `Signature`.
    pub fn for_source(info: &crate::source::SourceInfo) -> Option<Self> {
        let n = info.conditions.as_ref()?.len();
        let mut cfg = Self::new(n, info.tracking_period, info.fps);
        if !info.labelled {
            cfg.phase = PhaseSource::Tracking {
                min_ratio: 1.2,
                all_on: vec![0],
            };
        }
        Some(cfg)
    }

    /// Per slot of one period: whether the tracking lock treats it as all-on (empty without a
    /// tracking lock).
    #[must_use]
    pub fn all_on_mask(&self) -> Vec<bool> {
        let mut m = vec![false; self.period()];
        if let PhaseSource::Tracking { all_on, .. } = &self.phase {
            for &k in all_on {
                if let Some(v) = m.get_mut(k) {
                    *v = true;
                }
            }
        }
        m
    }

    /// Frames per schedule period: T with tracking frames, else N.
    pub fn period(&self) -> usize {
        self.tracking_period.map_or(self.conditions, |t| t as usize)
    }

    /// Checks every field; the error names the field, the value and the allowed range.
    #[allow(clippy::manual_is_multiple_of)] // is_multiple_of needs Rust 1.87; MSRV is 1.80
    pub fn validate(&self) -> Result<(), DemuxConfigError> {
        let n = self.conditions;
        if n == 0 || n > 4096 {
            return Err(DemuxConfigError::Conditions { value: n });
        }
        if let Some(t) = self.tracking_period {
            if t < 2 || (t as usize - 1) % n > 0 {
                return Err(DemuxConfigError::TrackingPeriod {
                    value: t,
                    conditions: n,
                });
            }
        }
        if !(self.fps.is_finite() && self.fps > 0.0) {
            return Err(DemuxConfigError::Fps { value: self.fps });
        }
        if self.max_reuse_cycles == 0 || self.max_reuse_cycles > 1000 {
            return Err(DemuxConfigError::MaxReuseCycles {
                value: self.max_reuse_cycles,
            });
        }
        if self.luminance_stride == 0 {
            return Err(DemuxConfigError::LuminanceStride { value: 0 });
        }
        match &self.phase {
            PhaseSource::Labels => {}
            PhaseSource::Tracking { min_ratio, all_on } => {
                if all_on.is_empty() {
                    return Err(DemuxConfigError::TrackingLockWithoutPeriod);
                }
                if let Some(&k) = all_on.iter().find(|&&k| k >= self.period()) {
                    return Err(DemuxConfigError::AllOnSlot {
                        slot: k,
                        period: self.period(),
                    });
                }
                if !(min_ratio.is_finite() && *min_ratio > 1.0) {
                    return Err(DemuxConfigError::MinRatio { value: *min_ratio });
                }
                let mask = self.all_on_mask();
                let p = mask.len();
                if let Some(shift) = (1..p).find(|&d| (0..p).all(|k| mask[k] == mask[(k + d) % p]))
                {
                    return Err(DemuxConfigError::AmbiguousSchedule {
                        all_on: all_on.clone(),
                        shift,
                    });
                }
            }
            PhaseSource::Signature {
                brightness,
                min_correlation,
            } => {
                if brightness.len() != self.period() {
                    return Err(DemuxConfigError::SignatureLength {
                        found: brightness.len(),
                        expected: self.period(),
                    });
                }
                let mean = brightness.iter().sum::<f32>() / brightness.len() as f32;
                if brightness.iter().all(|b| (b - mean).abs() < 1e-6) {
                    return Err(DemuxConfigError::SignatureFlat);
                }
                if !(*min_correlation > 0.0 && *min_correlation < 1.0) {
                    return Err(DemuxConfigError::MinCorrelation {
                        value: *min_correlation,
                    });
                }
            }
        }
        Ok(())
    }
}

/// A [`DemuxConfig`] field out of range.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum DemuxConfigError {
    /// `conditions` out of 1..=4096.
    #[error("demux: `conditions` = {value}, allowed 1..=4096")]
    Conditions {
        /// Value given.
        value: usize,
    },
    /// `tracking_period` with T-1 not a multiple of N.
    #[error("demux: `tracking_period` = {value}, must be T >= 2 with T-1 a multiple of the {conditions} conditions (e.g. {})", conditions + 1)]
    TrackingPeriod {
        /// Value given.
        value: u32,
        /// N.
        conditions: usize,
    },
    /// `fps` not positive.
    #[error("demux: `fps` = {value}, must be a positive number")]
    Fps {
        /// Value given.
        value: f64,
    },
    /// `max_reuse_cycles` out of range.
    #[error("demux: `max_reuse_cycles` = {value}, allowed 1..=1000")]
    MaxReuseCycles {
        /// Value given.
        value: u32,
    },
    /// `luminance_stride` zero.
    #[error("demux: `luminance_stride` = {value}, must be >= 1")]
    LuminanceStride {
        /// Value given.
        value: usize,
    },
    /// Tracking lock asked for without a tracking period.
    #[error("demux: phase lock `Tracking` needs an all-on slot (tracking frames, or a uniform / Y_00 condition); use `Signature` otherwise")]
    TrackingLockWithoutPeriod,
    /// An all-on slot outside the period.
    #[error("demux: all-on slot {slot} is outside the schedule period 0..{period}")]
    AllOnSlot {
        /// The slot.
        slot: usize,
        /// The period.
        period: usize,
    },
    /// The all-on slots repeat under a shift: the tracking lock could not tell the phase.
    #[error("demux: the all-on slots {all_on:?} repeat every {shift} frames, so a tracking lock cannot tell the phase; use `Signature`, or a schedule with tracking frames")]
    AmbiguousSchedule {
        /// The all-on slots.
        all_on: Vec<usize>,
        /// The smallest shift that maps them onto themselves.
        shift: usize,
    },
    /// `min_ratio` not > 1.
    #[error("demux: `min_ratio` = {value}, must be > 1 (e.g. 1.2)")]
    MinRatio {
        /// Value given.
        value: f32,
    },
    /// Signature of the wrong length.
    #[error("demux: signature has {found} entries, the schedule period is {expected} frames")]
    SignatureLength {
        /// Length given.
        found: usize,
        /// Period.
        expected: usize,
    },
    /// A constant signature cannot fix a phase.
    #[error("demux: signature brightness is constant; it cannot fix a phase")]
    SignatureFlat,
    /// `min_correlation` out of (0, 1).
    #[error("demux: `min_correlation` = {value}, allowed 0 < c < 1 (e.g. 0.9)")]
    MinCorrelation {
        /// Value given.
        value: f32,
    },
}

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

/// Counts of every demuxer decision.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct DemuxStats {
    /// Frames pushed.
    pub frames_in: u64,
    /// Tracking frames accepted (used for lock/alignment, not in a step).
    pub tracking: u64,
    /// Frames rejected as duplicates (index seen before).
    pub duplicates: u64,
    /// Frames rejected because they arrived after their step was made (out of order).
    pub late: u64,
    /// Frames that arrived out of order but still in time (accepted).
    pub reordered: u64,
    /// Frames rejected for a missing or out-of-range label.
    pub bad_label: u64,
    /// Frames rejected while the phase was not locked (or not confirmed).
    pub unlocked: u64,
    /// Index or timestamp jumps seen (a reordered frame makes one too).
    pub gaps: u64,
    /// Frames missing according to the gaps (less those that turned up late).
    pub missing_frames: u64,
    /// Timestamps that disagree with the indices by more than half a frame.
    pub timestamp_anomalies: u64,
    /// Phase locks acquired.
    pub locks: u64,
    /// Phase locks lost.
    pub lock_losses: u64,
    /// Steps numbered (emitted + skipped).
    pub steps: u64,
    /// Steps emitted.
    pub steps_emitted: u64,
    /// Steps skipped, missing frame (`SkipStep`).
    pub skipped_incomplete: u64,
    /// Steps skipped, reuse too old (`ReuseLast`).
    pub skipped_stale: u64,
    /// Frames carried over (`ReuseLast`), summed over steps.
    pub reused: u64,
    /// Frames first used by emitted steps.
    pub fresh_emitted: u64,
    /// Frames first used by skipped steps.
    pub fresh_skipped: u64,
    /// Accepted frames that never reached a step (warm-up at a lock loss or the end).
    pub never_stepped: u64,
}

impl DemuxStats {
    /// Frames rejected for any reason.
    pub fn rejected(&self) -> u64 {
        self.duplicates + self.late + self.bad_label + self.unlocked
    }
    /// Frames accepted into a step or as tracking.
    pub fn used(&self) -> u64 {
        self.fresh_emitted + self.tracking
    }
    /// Accepted frames that did not make it into an emitted step.
    pub fn dropped(&self) -> u64 {
        self.fresh_skipped + self.never_stepped
    }
    /// Frames pushed but in no bucket yet (held for phase confirmation or in an open cycle);
    /// zero after [`Demuxer::finish`].
    pub fn unaccounted(&self) -> i64 {
        self.frames_in as i64 - (self.used() + self.dropped() + self.rejected()) as i64
    }
}

#[derive(Clone)]
struct Item {
    meta: FrameMeta,
    frame: Arc<Frame>,
    luma: f32,
    late: bool,
}

#[derive(Clone)]
struct Entry {
    frame: Arc<Frame>,
    index: u64,
    ts: f64,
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

enum LockState {
    /// `Labels`: no lock needed.
    Off,
    /// Collecting a contiguous window to lock on.
    Seeking(VecDeque<Item>),
    /// Locked: `origin` is the index of a frame at schedule offset 0; `pending` frames wait for
    /// confirmation.
    Locked {
        origin: u64,
        pending: Vec<Item>,
        /// Luminance of the last confirmed tracking frame (tracking lock).
        last_tracking: f32,
    },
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
                if gap {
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

    fn label_at(&self, origin: u64, index: u64) -> Label {
        let p = self.cfg.period() as u64;
        let off = (index + p * (1 + origin / p) - origin) % p;
        schedule_label(off, self.cfg.conditions, self.cfg.tracking_period)
    }

    /// Drops the lock. `suspect`: the pending frames may be mislabelled, so they go back into
    /// the seek window; otherwise (a gap after them) they are released.
    fn lose_lock(&mut self, suspect: bool, out: &mut Vec<DemuxEvent>, why: &str) {
        match std::mem::replace(&mut self.lock, LockState::Seeking(VecDeque::new())) {
            LockState::Locked {
                origin, pending, ..
            } => {
                self.stats.lock_losses += 1;
                warn!(why, "demux: phase lock lost, re-locking");
                if suspect {
                    self.lock = LockState::Seeking(pending.into());
                } else {
                    for it in pending {
                        let label = self.label_at(origin, it.meta.index);
                        self.asm.push(&self.cfg, &mut self.stats, it, label, out);
                    }
                }
                self.asm.reset(&self.cfg, &mut self.stats, out);
            }
            // A gap while seeking: the window must be contiguous, so its frames are rejected
            // (issue 11: they used to vanish from the counts, being replaced before counted).
            LockState::Seeking(w) => self.stats.unlocked += w.len() as u64,
            LockState::Off => self.lock = LockState::Off,
        }
    }

    fn push_locking(&mut self, item: Item, out: &mut Vec<DemuxEvent>) {
        let p = self.cfg.period() as u64;
        match std::mem::replace(&mut self.lock, LockState::Off) {
            LockState::Off => unreachable!("push_locking without a lock"),
            LockState::Seeking(mut w) => {
                w.push_back(item);
                self.lock = LockState::Seeking(w);
                self.try_lock(out);
            }
            LockState::Locked {
                origin,
                mut pending,
                mut last_tracking,
            } => {
                let offset = |index: u64| ((index + p * (1 + origin / p) - origin) % p) as usize;
                let mut release = false;
                let mut lost = None;
                match &self.cfg.phase {
                    PhaseSource::Tracking { min_ratio, .. } => {
                        let bright = self.cfg.all_on_mask();
                        if bright[offset(item.meta.index)] {
                            let max_cond = pending
                                .iter()
                                .filter(|it| !bright[offset(it.meta.index)])
                                .map(|it| it.luma)
                                .fold(0.0f32, f32::max);
                            if item.luma >= min_ratio * max_cond {
                                last_tracking = item.luma;
                                release = true;
                            } else {
                                lost = Some("all-on frame not where the lock expects it");
                            }
                        } else if item.luma * min_ratio > last_tracking {
                            lost = Some("bright frame where the lock expects a condition");
                        }
                        pending.push(item);
                    }
                    PhaseSource::Signature {
                        brightness,
                        min_correlation,
                    } => {
                        let end_of_period = offset(item.meta.index) == p as usize - 1;
                        pending.push(item);
                        if end_of_period {
                            let lum: Vec<f32> = pending.iter().map(|it| it.luma).collect();
                            let sig: Vec<f32> = pending
                                .iter()
                                .map(|it| brightness[offset(it.meta.index)])
                                .collect();
                            // A short tail right after locking is confirmed by the lock window.
                            if lum.len() < 3 || pearson(&lum, &sig) >= *min_correlation {
                                release = true;
                            } else {
                                lost = Some("cycle brightness no longer matches the signature");
                            }
                        }
                    }
                    PhaseSource::Labels => unreachable!("labels need no lock"),
                }
                if release {
                    for it in std::mem::take(&mut pending) {
                        let l = self.label_at(origin, it.meta.index);
                        self.asm.push(&self.cfg, &mut self.stats, it, l, out);
                    }
                }
                self.lock = LockState::Locked {
                    origin,
                    pending,
                    last_tracking,
                };
                if let Some(why) = lost {
                    self.lose_lock(true, out, why);
                    self.try_lock(out);
                }
            }
        }
    }

    /// Tries to lock on the seek window; on success releases the confirmed frames.
    fn try_lock(&mut self, out: &mut Vec<DemuxEvent>) {
        let p = self.cfg.period();
        let need = 2 * p;
        let LockState::Seeking(w) = &mut self.lock else {
            return;
        };
        if w.len() < need {
            return;
        }
        while w.len() > need {
            w.pop_front();
            self.stats.unlocked += 1;
        }
        let lum: Vec<f32> = w.iter().map(|it| it.luma).collect();
        // Returns the window position of a frame at schedule offset 0.
        let found: Option<usize> = match &self.cfg.phase {
            PhaseSource::Tracking { min_ratio, .. } => {
                // Window position j has schedule offset (j + p - ph) % p. The lock needs exactly
                // one phase to fit (validation excludes schedules where two always would).
                let bright = self.cfg.all_on_mask();
                let fits: Vec<usize> = (0..p)
                    .filter(|&ph| {
                        let on_slot = |j: usize| bright[(j + p - ph) % p];
                        let on = (0..lum.len())
                            .filter(|&j| on_slot(j))
                            .map(|j| lum[j])
                            .fold(f32::MAX, f32::min);
                        let off = (0..lum.len())
                            .filter(|&j| !on_slot(j))
                            .map(|j| lum[j])
                            .fold(0.0f32, f32::max);
                        on >= min_ratio * off
                    })
                    .collect();
                (fits.len() == 1).then(|| fits[0])
            }
            PhaseSource::Signature {
                brightness,
                min_correlation,
            } => {
                let mut scores: Vec<(f32, usize)> = (0..p)
                    .map(|ph| {
                        // Window position j has schedule offset (j + p - ph) % p.
                        let sig: Vec<f32> = (0..lum.len())
                            .map(|j| brightness[(j + p - ph) % p])
                            .collect();
                        (pearson(&lum, &sig), ph)
                    })
                    .collect();
                scores.sort_by(|a, b| b.0.total_cmp(&a.0));
                let margin = scores.get(1).map_or(1.0, |s| scores[0].0 - s.0);
                let ph = scores[0].1;
                // Each half of the window must match on its own: a window that straddles a
                // phase slip matches worse in one half, and is not locked on.
                let halves_ok = (0..2).all(|h| {
                    let r = h * p..(h + 1) * p;
                    let sig: Vec<f32> = r.clone().map(|j| brightness[(j + p - ph) % p]).collect();
                    pearson(&lum[r], &sig) >= *min_correlation
                });
                (scores[0].0 >= *min_correlation && margin >= 0.05 && halves_ok).then_some(ph)
            }
            PhaseSource::Labels => None,
        };
        let Some(ph) = found else {
            // No lock yet: drop the oldest frame and wait for more.
            if let LockState::Seeking(w) = &mut self.lock {
                w.pop_front();
                self.stats.unlocked += 1;
            }
            return;
        };
        let LockState::Seeking(w) = std::mem::replace(&mut self.lock, LockState::Off) else {
            unreachable!()
        };
        let origin = w[ph].meta.index;
        self.stats.locks += 1;
        info!(origin, "demux: phase locked");
        let mut last_tracking = 0.0;
        let tracking_lock = matches!(self.cfg.phase, PhaseSource::Tracking { .. });
        // With a tracking lock, frames before the first all-on frame in the window are only
        // confirmed on one side: reject them. Frames after the last one wait for the next.
        let bright = self.cfg.all_on_mask();
        let on_slot = |j: usize| bright[(j + p - ph) % p];
        let first_on = (0..w.len()).find(|&j| on_slot(j)).unwrap_or(0);
        let last_on = (0..w.len())
            .rev()
            .find(|&j| on_slot(j))
            .unwrap_or(w.len() - 1);
        let mut pending = Vec::new();
        for (j, it) in w.into_iter().enumerate() {
            if tracking_lock && j < first_on {
                self.stats.unlocked += 1;
                continue;
            }
            if tracking_lock && j > last_on {
                pending.push(it);
                continue;
            }
            if tracking_lock && on_slot(j) {
                last_tracking = it.luma;
            }
            let label = self.label_at(origin, it.meta.index);
            self.asm.push(&self.cfg, &mut self.stats, it, label, out);
        }
        self.lock = LockState::Locked {
            origin,
            pending,
            last_tracking,
        };
    }
}

fn pearson(a: &[f32], b: &[f32]) -> f32 {
    let n = a.len() as f64;
    let ma = a.iter().map(|&v| v as f64).sum::<f64>() / n;
    let mb = b.iter().map(|&v| v as f64).sum::<f64>() / n;
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (&x, &y) in a.iter().zip(b) {
        let (dx, dy) = (x as f64 - ma, y as f64 - mb);
        sab += dx * dy;
        saa += dx * dx;
        sbb += dy * dy;
    }
    if saa <= 0.0 || sbb <= 0.0 {
        0.0
    } else {
        (sab / (saa * sbb).sqrt()) as f32
    }
}

/// Makes steps from labelled frames.
struct Assembler {
    n: usize,
    /// Block: the open cycle's key (`index - condition`) and slots.
    open: Option<(i64, Vec<Option<Entry>>, u32)>,
    /// Highest closed cycle key (block).
    closed_key: Option<i64>,
    /// Newest frame of each condition (sliding), or the last closed cycle's (block, for reuse).
    latest: Vec<Option<Entry>>,
    /// Sliding: accepted frames not yet assigned to a step.
    pending_fresh: u32,
    /// Sliding: newest index assembled.
    newest: Option<u64>,
    next_step: u64,
    /// The newest tracking frames, oldest first (the last is the newest).
    history: std::collections::VecDeque<TrackingFrame>,
}

impl Assembler {
    fn new(cfg: &DemuxConfig) -> Self {
        Self {
            n: cfg.conditions,
            open: None,
            closed_key: None,
            latest: vec![None; cfg.conditions],
            pending_fresh: 0,
            newest: None,
            next_step: 0,
            history: std::collections::VecDeque::new(),
        }
    }

    /// Frames within one cycle of the newest: index distance below this.
    fn window(cfg: &DemuxConfig) -> u64 {
        cfg.conditions as u64 + u64::from(cfg.tracking_period.is_some())
    }

    fn push(
        &mut self,
        cfg: &DemuxConfig,
        stats: &mut DemuxStats,
        item: Item,
        label: Label,
        out: &mut Vec<DemuxEvent>,
    ) {
        let i = item.meta.index;
        let c = match label {
            Label::Tracking => {
                stats.tracking += 1;
                if self.history.len() == TRACKING_HISTORY {
                    self.history.pop_front();
                }
                self.history.push_back(TrackingFrame {
                    index: i,
                    timestamp: item.meta.timestamp,
                    frame: item.frame,
                });
                return;
            }
            Label::Condition(c) => c as usize,
            Label::Unknown => unreachable!("assembler gets labelled frames"),
        };
        let entry = Entry {
            frame: item.frame,
            index: i,
            ts: item.meta.timestamp,
        };
        match cfg.mode {
            DemuxMode::Block => {
                let key = i as i64 - c as i64;
                if self.closed_key.is_some_and(|k| key <= k)
                    || self.open.as_ref().is_some_and(|(k, _, _)| key < *k)
                {
                    stats.late += 1;
                    info!(
                        frame = i,
                        "demux: frame arrived after its cycle was closed, rejected"
                    );
                    return;
                }
                if self.open.as_ref().is_some_and(|(k, _, _)| key > *k) {
                    self.close(cfg, stats, out);
                }
                let n = self.n;
                let (_, slots, fresh) = self.open.get_or_insert_with(|| (key, vec![None; n], 0));
                slots[c] = Some(entry);
                *fresh += 1;
                if item.late {
                    stats.reordered += 1;
                }
                if slots.iter().all(Option::is_some) {
                    self.close(cfg, stats, out);
                }
            }
            DemuxMode::Sliding => {
                if self.newest.is_some_and(|n| i < n) {
                    stats.late += 1;
                    info!(frame = i, "demux: late frame in sliding mode, rejected");
                    return;
                }
                self.newest = Some(i);
                self.latest[c] = Some(entry);
                self.pending_fresh += 1;
                if self.latest.iter().any(Option::is_none) {
                    return; // warm-up
                }
                let w = Self::window(cfg);
                let mut reused = vec![false; self.n];
                let mut reason = None;
                for (k, e) in self.latest.iter().enumerate() {
                    let age = i - e.as_ref().map_or(0, |e| e.index);
                    if age >= w {
                        match cfg.policy {
                            GapPolicy::SkipStep => reason = Some(SkipReason::Incomplete),
                            GapPolicy::ReuseLast if age < w * (1 + cfg.max_reuse_cycles as u64) => {
                                reused[k] = true
                            }
                            GapPolicy::ReuseLast => reason = Some(SkipReason::Stale),
                        }
                    }
                }
                let fresh = std::mem::take(&mut self.pending_fresh);
                let entries: Vec<Entry> = self.latest.iter().flatten().cloned().collect();
                self.emit(stats, entries, reused, fresh, reason, out);
            }
        }
    }

    /// Closes the open block cycle (policy applies).
    fn close(&mut self, cfg: &DemuxConfig, stats: &mut DemuxStats, out: &mut Vec<DemuxEvent>) {
        let Some((key, slots, fresh)) = self.open.take() else {
            return;
        };
        self.closed_key = Some(key);
        let p = cfg.period() as i64;
        let mut reused = vec![false; self.n];
        let mut reason = None;
        let mut entries = Vec::with_capacity(self.n);
        for (c, s) in slots.iter().enumerate() {
            match (s, &self.latest[c], cfg.policy) {
                (Some(e), _, _) => entries.push(e.clone()),
                (None, _, GapPolicy::SkipStep) => reason = Some(SkipReason::Incomplete),
                (None, Some(prev), GapPolicy::ReuseLast)
                    if key - (prev.index as i64 - c as i64) <= p * cfg.max_reuse_cycles as i64 =>
                {
                    reused[c] = true;
                    entries.push(prev.clone());
                }
                (None, _, GapPolicy::ReuseLast) => reason = Some(SkipReason::Stale),
            }
        }
        for (c, s) in slots.into_iter().enumerate() {
            if let Some(e) = s {
                self.latest[c] = Some(e);
            }
        }
        self.emit(stats, entries, reused, fresh, reason, out);
    }

    fn emit(
        &mut self,
        stats: &mut DemuxStats,
        entries: Vec<Entry>,
        reused: Vec<bool>,
        fresh: u32,
        reason: Option<SkipReason>,
        out: &mut Vec<DemuxEvent>,
    ) {
        let step = self.next_step;
        self.next_step += 1;
        stats.steps += 1;
        if let Some(reason) = reason {
            match reason {
                SkipReason::Incomplete => stats.skipped_incomplete += 1,
                SkipReason::Stale => stats.skipped_stale += 1,
            }
            stats.fresh_skipped += fresh as u64;
            info!(step, ?reason, "demux: step skipped");
            out.push(DemuxEvent::Skipped {
                step,
                fresh,
                reason,
            });
            return;
        }
        let (lo, hi) = entries.iter().fold((f64::MAX, f64::MIN), |(lo, hi), e| {
            (lo.min(e.ts), hi.max(e.ts))
        });
        let nre = reused.iter().filter(|r| **r).count() as u64;
        stats.reused += nre;
        if nre > 0 {
            debug!(step, reused = nre, "demux: step reuses earlier frames");
        }
        stats.steps_emitted += 1;
        stats.fresh_emitted += fresh as u64;
        out.push(DemuxEvent::Step(BasisSet {
            step,
            timestamp: 0.5 * (lo + hi),
            indices: entries.iter().map(|e| e.index).collect(),
            timestamps: entries.iter().map(|e| e.ts).collect(),
            frames: entries.into_iter().map(|e| e.frame).collect(),
            reused,
            fresh,
            tracking: self.history.back().map(|t| t.frame.clone()),
            tracking_frames: self.history.iter().cloned().collect(),
        }));
    }

    /// Closes what is open and forgets history (end of stream or a lost phase lock).
    fn reset(&mut self, cfg: &DemuxConfig, stats: &mut DemuxStats, out: &mut Vec<DemuxEvent>) {
        self.close(cfg, stats, out);
        if self.pending_fresh > 0 {
            stats.never_stepped += self.pending_fresh as u64;
            info!(
                frames = self.pending_fresh,
                "demux: frames never reached a step"
            );
        }
        self.pending_fresh = 0;
        self.latest = vec![None; self.n];
        self.history.clear();
        // Keep `closed_key` and `newest`: later frames of closed cycles are still late.
    }
}
