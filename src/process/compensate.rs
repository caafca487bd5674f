//! Motion compensation in `relume process` (`[motion] compensate = "tracking"`): the optical flow
//! between a basis set's two newest tracking frames, computed once per pair and shared by every
//! step (and worker) that needs it, and the compensated relight of [`crate::flow`] with each
//! photograph's capture time. A step with fewer than two tracking frames behind it (the first
//! period after the start or a lost lock) is relit unwarped and counted.

use super::config::{Compensate, MotionCfg};
use crate::flow::{estimate, relight_compensated, time_offsets, Flow, FlowSettings, WarpCounts};
use relume_pipeline::demux::BasisSet;
use relume_pipeline::sink::AttrValue;
use relume_pipeline::source::BoxError;
use std::collections::VecDeque;
use std::sync::{Arc, Mutex, OnceLock};

/// Flows kept: a sliding run's steps use one pair for a whole period, and workers finish steps
/// at most a dispatch window apart, so a few pairs cover every step in flight.
const CACHE_PAIRS: usize = 4;

type Slot = Arc<OnceLock<Arc<Flow>>>;

/// Whole-run counts of the compensation.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct CompensationTotals {
    /// Steps relit along a flow.
    pub steps: u64,
    /// Steps relit unwarped for want of two tracking frames.
    pub steps_without_flow: u64,
    /// Flows computed (one per tracking pair).
    pub flows: u64,
    /// Sample counts summed over the compensated steps.
    pub counts: WarpCounts,
}

/// The compensation stage state shared by the relight workers.
pub struct Compensator {
    settings: FlowSettings,
    cache: Mutex<VecDeque<((u64, u64), Slot)>>,
    totals: Mutex<CompensationTotals>,
}

impl Compensator {
    /// The compensator a run's `[motion]` asks for (`None` for `compensate = "none"`).
    #[must_use]
    pub fn for_run(cfg: &MotionCfg) -> Option<Self> {
        (cfg.compensate == Compensate::Tracking).then(|| {
            Self::new(FlowSettings {
                scale: cfg.flow_resolution.scale(),
                ..FlowSettings::default()
            })
        })
    }

    /// A compensator with these flow settings.
    #[must_use]
    pub fn new(settings: FlowSettings) -> Self {
        Self {
            settings,
            cache: Mutex::new(VecDeque::new()),
            totals: Mutex::new(CompensationTotals::default()),
        }
    }

    /// The whole run's counts so far.
    #[must_use]
    pub fn totals(&self) -> CompensationTotals {
        *self.totals.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// The flow between tracking frames `ka` → `kb` (computed once, whoever asks first).
    fn flow(&self, key: (u64, u64), compute: impl FnOnce() -> Flow) -> Arc<Flow> {
        let slot = {
            let mut c = self.cache.lock().unwrap_or_else(|e| e.into_inner());
            match c.iter().find(|(k, _)| *k == key) {
                Some((_, s)) => s.clone(),
                None => {
                    if c.len() == CACHE_PAIRS {
                        c.pop_front();
                    }
                    let s: Slot = Arc::default();
                    c.push_back((key, s.clone()));
                    s
                }
            }
        };
        let mut fresh = false;
        let f = slot
            .get_or_init(|| {
                fresh = true;
                Arc::new(compute())
            })
            .clone();
        if fresh {
            self.totals.lock().unwrap_or_else(|e| e.into_inner()).flows += 1;
        }
        f
    }

    /// Relights `inputs` (the set's photographs, planar f16) into `out` along the flow between the
    /// set's two newest tracking frames; `Ok(None)` (nothing written) when it has fewer than two.
    ///
    /// # Errors
    /// Mismatched buffers, or tracking frames of another size than the photographs.
    pub fn relight(
        &self,
        set: &BasisSet,
        inputs: &[&[half::f16]],
        coefs: &[[f32; 3]],
        width: usize,
        height: usize,
        out: &mut [f32],
    ) -> Result<Option<WarpCounts>, BoxError> {
        let n = set.tracking_frames.len();
        let taus = if n >= 2 {
            let (a, b) = (&set.tracking_frames[n - 2], &set.tracking_frames[n - 1]);
            time_offsets(&set.timestamps, set.timestamp, a.timestamp, b.timestamp)
                .map(|t| (t, a, b))
        } else {
            None
        };
        let Some((taus, a, b)) = taus else {
            self.totals
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .steps_without_flow += 1;
            return Ok(None);
        };
        for f in [&a.frame, &b.frame] {
            if f.width() != width || f.height() != height {
                return Err(format!(
                    "step {}: tracking frame is {}×{}, photographs {width}×{height}",
                    set.step,
                    f.width(),
                    f.height()
                )
                .into());
            }
        }
        let s = self.settings;
        let flow = self.flow((a.index, b.index), || {
            estimate(a.frame.data(), b.frame.data(), width, height, &s)
        });
        // The flow is measured at the first tracking frame's positions; move it to the step's.
        let sigma = ((set.timestamp - a.timestamp) / (b.timestamp - a.timestamp)) as f32;
        let flow = flow.at_instant(sigma);
        let counts = relight_compensated(inputs, coefs, &taus, &flow, out)
            .map_err(|e| format!("step {}: {e}", set.step))?;
        let mut t = self.totals.lock().unwrap_or_else(|e| e.into_inner());
        t.steps += 1;
        t.counts += counts;
        Ok(Some(counts))
    }
}

/// A compensated step's frame attributes: the share of pixels with unreliable flow and of samples
/// that fell outside the image.
#[must_use]
pub fn attributes(w: &WarpCounts) -> Vec<(String, AttrValue)> {
    let share = |n: u64, of: u64| if of == 0 { 0.0 } else { n as f32 / of as f32 };
    vec![
        (
            "relume.motionUnreliable".into(),
            AttrValue::Float(share(w.unreliable, w.pixels)),
        ),
        (
            "relume.motionBorder".into(),
            AttrValue::Float(share(w.border, w.border + w.warped)),
        ),
    ]
}
