//! Motion compensation in `relume process` (`[motion] compensate = "tracking"`): the optical flow
//! between a basis set's two newest tracking frames, computed once per pair and shared by every
//! step (and worker) that needs it, and the compensated relight with each photograph's capture
//! time: `warp = "reference"` (default) warps each photograph once to the pair's second frame,
//! cached and shared by the steps that use it, relights, and warps the relit frame to the step
//! ([`crate::flow::warp`]); `warp = "direct"` samples all N photographs along the flow every
//! step ([`crate::flow::relight_compensated`]). A step with fewer than two tracking frames behind
//! it (the first period after the start or a lost lock) is relit unwarped and counted.

use super::config::{Compensate, FlowResolution, MotionCfg, WarpMode};
use crate::flow::warp::{warp_planar, warp_planar_many};
use crate::flow::{
    estimate_grid, relight_compensated, time_offsets, Flow, FlowGrid, FlowSettings, WarpCounts,
    WarpError,
};
use half::f16;
use relume_pipeline::demux::{BasisSet, TrackingFrame};
use relume_pipeline::sink::AttrValue;
use relume_pipeline::source::BoxError;
use std::collections::VecDeque;
use std::sync::{Arc, Mutex, OnceLock};

/// Flows kept: a sliding run's steps use one pair for a whole period, and workers finish steps
/// at most a dispatch window apart, so a few pairs cover every step in flight.
const CACHE_PAIRS: usize = 4;

/// `m` locked; a poisoned lock's data is still consistent here (counts and spare buffers).
fn locked<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// One cached value: filled once, shared by every step that asks.
type Slot<V> = Arc<OnceLock<Arc<V>>>;

/// A bounded cache of values computed once, whoever asks first (oldest key evicted).
struct OnceCache<K, V> {
    slots: Mutex<VecDeque<(K, Slot<V>)>>,
}

impl<K: PartialEq + Copy, V> OnceCache<K, V> {
    fn new() -> Self {
        Self {
            slots: Mutex::new(VecDeque::new()),
        }
    }

    /// The value for `key` (computed by `compute` if absent) and whether this call computed it.
    fn get(&self, key: K, cap: usize, compute: impl FnOnce() -> V) -> (Arc<V>, bool) {
        let (slot, _) = self.slot(key, cap);
        let mut fresh = false;
        let v = slot
            .get_or_init(|| {
                fresh = true;
                Arc::new(compute())
            })
            .clone();
        (v, fresh)
    }

    /// The slot for `key` (inserted empty if absent, evicting the oldest beyond `cap`), and
    /// the slots evicted. The caller fills an empty slot with `set` (a batch computes several).
    fn slot(&self, key: K, cap: usize) -> (Slot<V>, Vec<Slot<V>>) {
        let mut evicted = Vec::new();
        let mut c = locked(&self.slots);
        let s = match c.iter().find(|(k, _)| *k == key) {
            Some((_, s)) => s.clone(),
            None => {
                while c.len() >= cap.max(1) {
                    evicted.extend(c.pop_front().map(|(_, s)| s));
                }
                let s: Slot<V> = Arc::default();
                c.push_back((key, s.clone()));
                s
            }
        };
        (s, evicted)
    }
}

/// Aligned photographs' buffers kept for reuse beyond a window's worth (a 1080p one is 12 MB:
/// allocating it fresh costs its page faults and a zero fill, ~1 ms). A pair change re-aligns
/// a whole window while the previous pair's photographs are evicted, so the spare list holds
/// up to N + this many (N = photographs per step); with 4 in all, as before, most of each
/// period's N new buffers were fresh allocations: 120 000 more page faults in the motion
/// bench's end-to-end runs (`cargo bench --bench motion`), ~0.4 ms a step.
const FREE_SPARE: usize = 4;

/// The flow of one tracking pair: on its grid at the first frame's instant, moved to the second
/// frame's (the reference instant), and upsampled to every pixel for the direct warp.
struct PairFlow {
    grid: FlowGrid,
    at_b: OnceLock<FlowGrid>,
    full: OnceLock<Flow>,
}

/// A photograph warped to its tracking pair's reference instant (`None`: it needed no warp).
struct Aligned {
    data: Option<Vec<f16>>,
    counts: WarpCounts,
}

/// Whole-run counts of the compensation.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct CompensationTotals {
    /// Steps relit along a flow.
    pub steps: u64,
    /// Steps relit unwarped for want of two tracking frames.
    pub steps_without_flow: u64,
    /// Flows computed (one per tracking pair).
    pub flows: u64,
    /// Photographs warped to a reference instant (`warp = "reference"`: once per photograph
    /// and tracking pair, shared by the steps that use it).
    pub aligned_photos: u64,
    /// Sample counts summed over the compensated steps.
    pub counts: WarpCounts,
}

/// The compensation stage state shared by the relight workers.
pub struct Compensator {
    settings: FlowSettings,
    mode: WarpMode,
    flows: OnceCache<(u64, u64), PairFlow>,
    aligned: OnceCache<(u64, (u64, u64)), Result<Aligned, WarpError>>,
    scratch: Mutex<Vec<Vec<f32>>>,
    free: Mutex<Vec<Vec<f16>>>,
    totals: Mutex<CompensationTotals>,
    /// Held while a batch of photographs is aligned (see `relight_reference`).
    align_lock: Mutex<()>,
    /// `[motion] flow_resolution`, resolved against the photographs' width per flow (`None`:
    /// `settings.scale` as given).
    resolution: Option<FlowResolution>,
}

impl Compensator {
    /// The compensator a run's `[motion]` asks for (`None` for `compensate = "none"`).
    #[must_use]
    pub fn for_run(cfg: &MotionCfg) -> Option<Self> {
        (cfg.compensate == Compensate::Tracking).then(|| {
            Self::new(FlowSettings::default(), cfg.warp).with_resolution(cfg.flow_resolution)
        })
    }

    /// A compensator with these flow settings and warp.
    #[must_use]
    pub fn new(settings: FlowSettings, mode: WarpMode) -> Self {
        Self {
            settings,
            mode,
            flows: OnceCache::new(),
            aligned: OnceCache::new(),
            scratch: Mutex::new(Vec::new()),
            free: Mutex::new(Vec::new()),
            totals: Mutex::new(CompensationTotals::default()),
            align_lock: Mutex::new(()),
            resolution: None,
        }
    }

    /// The flow grid chosen per run from `[motion] flow_resolution` and the photographs' width
    /// (`auto` depends on it), instead of the settings' fixed scale.
    #[must_use]
    pub fn with_resolution(mut self, r: FlowResolution) -> Self {
        self.resolution = Some(r);
        self
    }

    /// The flow resolution divisor for `width`-pixel-wide photographs.
    #[must_use]
    pub fn flow_scale(&self, width: usize) -> usize {
        self.resolution
            .map_or(self.settings.scale, |r| r.scale_for(width))
    }

    /// The whole run's counts so far.
    #[must_use]
    pub fn totals(&self) -> CompensationTotals {
        *self.lock_totals()
    }

    fn lock_totals(&self) -> std::sync::MutexGuard<'_, CompensationTotals> {
        locked(&self.totals)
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
            self.lock_totals().steps_without_flow += 1;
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
        let s = FlowSettings {
            scale: self.flow_scale(width),
            ..self.settings
        };
        let (pair, fresh) = self
            .flows
            .get((a.index, b.index), CACHE_PAIRS, || PairFlow {
                grid: estimate_grid(a.frame.data(), b.frame.data(), width, height, &s),
                at_b: OnceLock::new(),
                full: OnceLock::new(),
            });
        if fresh {
            self.lock_totals().flows += 1;
        }
        // The flow is measured at the first tracking frame's positions; move it to the step's.
        let sigma = ((set.timestamp - a.timestamp) / (b.timestamp - a.timestamp)) as f32;
        let counts = match self.mode {
            WarpMode::Direct => {
                let full = pair.full.get_or_init(|| pair.grid.to_flow());
                relight_compensated(inputs, coefs, &taus, &full.at_instant(sigma), out)
            }
            WarpMode::Reference => self.relight_reference(set, inputs, coefs, &pair, [a, b], out),
        }
        .map_err(|e| format!("step {}: {e}", set.step))?;
        let mut t = self.lock_totals();
        t.steps += 1;
        t.counts += counts;
        Ok(Some(counts))
    }

    /// Keeps the buffers of evicted aligned photographs that no step holds any more.
    fn recycle(&self, evicted: Vec<Slot<Result<Aligned, WarpError>>>, keep: usize) {
        for slot in evicted {
            let Some(v) = Arc::try_unwrap(slot).ok().and_then(OnceLock::into_inner) else {
                continue;
            };
            if let Ok(Ok(Aligned { data: Some(d), .. })) = Arc::try_unwrap(v) {
                let mut f = locked(&self.free);
                if f.len() < keep {
                    f.push(d);
                }
            }
        }
    }

    /// The reference-instant relight (see [`crate::flow::warp`]): each photograph warped to the
    /// second tracking frame's instant `t_b` (cached per photograph and pair), relit by the plain
    /// kernel, and the relit frame warped to the step's instant.
    fn relight_reference(
        &self,
        set: &BasisSet,
        inputs: &[&[f16]],
        coefs: &[[f32; 3]],
        pair: &PairFlow,
        [a, b]: [&TrackingFrame; 2],
        out: &mut [f32],
    ) -> Result<WarpCounts, WarpError> {
        let span = b.timestamp - a.timestamp;
        if set.timestamps.len() != inputs.len() || set.indices.len() != inputs.len() {
            return Err(WarpError::CountMismatch {
                photos: inputs.len(),
                coefs: coefs.len(),
                taus: set.timestamps.len().min(set.indices.len()),
            });
        }
        let at_b = pair.at_b.get_or_init(|| pair.grid.at_instant(1.0));
        let plane = out.len() / 3;
        let cap = 2 * inputs.len() + 4;
        // Each photograph's slot: cached per photograph and pair, except a width edit's
        // replacement (not the frame's own photograph), which gets a slot of its own.
        let mut slots = Vec::with_capacity(inputs.len());
        for (c, img) in inputs.iter().enumerate() {
            let own = set
                .frames
                .get(c)
                .is_some_and(|f| std::ptr::eq(f.data().as_ptr(), img.as_ptr()));
            if own {
                let (slot, evicted) = self.aligned.slot((set.indices[c], (a.index, b.index)), cap);
                self.recycle(evicted, inputs.len() + FREE_SPARE);
                slots.push(slot);
            } else {
                slots.push(Arc::default());
            }
        }
        // The photographs no step has aligned yet, warped in one batch (a pair change brings a
        // window's worth: the field's rows are upsampled once for all of them). One batch at a
        // time: a worker that finds a photograph missing waits for the batch in flight (which
        // may hold it) instead of warping it a second time; the lock is released before the
        // relight.
        let tau_of = |c: usize| ((set.timestamps[c] - b.timestamp) / span) as f32;
        let empty = |slots: &[Arc<OnceLock<_>>]| -> Vec<usize> {
            (0..slots.len())
                .filter(|&c| slots[c].get().is_none())
                .collect()
        };
        let batch = (!empty(&slots).is_empty()).then(|| locked(&self.align_lock));
        let zero_field = at_b.is_zero();
        let (copies, warps): (Vec<usize>, Vec<usize>) = empty(&slots)
            .into_iter()
            .partition(|&c| tau_of(c) == 0.0 || zero_field);
        for c in copies {
            let _ = slots[c].set(Arc::new(Ok(Aligned {
                data: None,
                counts: WarpCounts::default(),
            })));
        }
        if !warps.is_empty() {
            let mut bufs: Vec<Vec<f16>> = warps
                .iter()
                .map(|&c| {
                    let mut d = locked(&self.free).pop().unwrap_or_default();
                    d.resize(inputs[c].len(), f16::ZERO);
                    d
                })
                .collect();
            let srcs: Vec<&[f16]> = warps.iter().map(|&c| inputs[c]).collect();
            let taus: Vec<f32> = warps.iter().map(|&c| tau_of(c)).collect();
            let mut views: Vec<&mut [f16]> = bufs.iter_mut().map(Vec::as_mut_slice).collect();
            let result = warp_planar_many(&srcs, at_b, &taus, &mut views);
            drop(views);
            match result {
                Ok(counts) => {
                    for ((&c, d), n) in warps.iter().zip(bufs).zip(counts) {
                        let v = Arc::new(Ok(Aligned {
                            data: Some(d),
                            counts: n,
                        }));
                        // Filled meanwhile (only a slot of its own, which no other step sees,
                        // could be, so this does not happen): keep its value.
                        if slots[c].set(v).is_ok() {
                            self.lock_totals().aligned_photos += 1;
                        }
                    }
                }
                Err(e) => {
                    for &c in &warps {
                        let _ = slots[c].set(Arc::new(Err(e.clone())));
                    }
                }
            }
        }
        drop(batch);
        let aligned: Vec<Arc<Result<Aligned, WarpError>>> = slots
            .iter()
            .map(|s| s.get().cloned().expect("every slot was filled above"))
            .collect();
        let mut counts = WarpCounts::default();
        let mut views: Vec<&[f16]> = Vec::with_capacity(inputs.len());
        for (v, img) in aligned.iter().zip(inputs) {
            let a = v.as_ref().as_ref().map_err(Clone::clone)?;
            counts.border += a.counts.border;
            counts.warped += a.counts.warped;
            views.push(a.data.as_deref().unwrap_or(img));
        }
        let sigma = ((set.timestamp - a.timestamp) / span) as f32;
        let tau = ((b.timestamp - set.timestamp) / span) as f32;
        let to_step = pair.grid.at_instant(sigma);
        let relight = |dst: &mut [f32]| {
            crate::relight::relight_planar_f16(&views, coefs, plane, dst)
                .map_err(|e| WarpError::Relight(e.to_string()))
        };
        if tau == 0.0 || to_step.is_zero() {
            // The step's warp would be a copy: relight straight into the output.
            relight(out)?;
            counts.pixels = plane as u64;
            return Ok(counts);
        }
        let mut relit = locked(&self.scratch).pop().unwrap_or_default();
        relit.resize(3 * plane, 0.0);
        let result = relight(&mut relit).and_then(|()| warp_planar(&relit, &to_step, tau, out));
        locked(&self.scratch).push(relit);
        let o = result?;
        counts.pixels = o.pixels;
        counts.unreliable = o.unreliable;
        counts.border += o.border;
        counts.warped += o.warped;
        Ok(counts)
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
