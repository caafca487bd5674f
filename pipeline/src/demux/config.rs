//! The demuxer's configuration: how frames become steps ([`DemuxMode`]), what a missing frame
//! does ([`GapPolicy`]), where labels come from ([`PhaseSource`]), and [`DemuxConfig::validate`],
//! whose [`DemuxConfigError`] names the field, the value and the allowed range.

use serde::Serialize;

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
    /// Whether a frame's index is its position on the capture's frame grid, so that the phase a
    /// lock found still holds after a gap (an image sequence's frame numbers, a video's
    /// presentation times). Then a gap keeps the lock (and a lock may be found across one),
    /// costing only the steps it leaves incomplete; otherwise (a camera whose counter may
    /// restart) it drops the lock.
    pub indices_are_positions: bool,
    /// The relative exposure of each slot of a schedule period (empty: all 1). The signature
    /// lock divides a frame's brightness by its slot's exposure before correlating it with the
    /// prediction; the tracking lock compares brightness as captured (an all-on frame must stay
    /// the brightest, `min_ratio` above every exposed condition).
    pub slot_exposure: Vec<f32>,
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
            indices_are_positions: false,
            slot_exposure: Vec::new(),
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

    /// The exposure of schedule slot `offset` (1 without `slot_exposure`).
    #[must_use]
    pub fn exposure_at(&self, offset: usize) -> f32 {
        self.slot_exposure.get(offset).copied().unwrap_or(1.0)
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
        if !self.slot_exposure.is_empty()
            && (self.slot_exposure.len() != self.period()
                || self
                    .slot_exposure
                    .iter()
                    .any(|e| !(e.is_finite() && *e > 0.0)))
        {
            return Err(DemuxConfigError::SlotExposure {
                found: self.slot_exposure.len(),
                expected: self.period(),
            });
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
    /// `slot_exposure` of another length than the period, or an exposure not finite and > 0.
    #[error("demux: `slot_exposure` has {found} entries, expected none or one finite positive exposure per slot of the period ({expected})")]
    SlotExposure {
        /// Entries given.
        found: usize,
        /// The period.
        expected: usize,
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
