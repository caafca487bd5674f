//! The relight stage of `relume process`: per time step, the weight track's fit, edited (the run's
//! keyframed edits, or a control server's), turned into per-photograph coefficients and applied to
//! the basis set's frames; and the live controls a control server shares with it.

use super::track::WeightTrack;
use crate::relight::{relight_planar_f16, RelightPlan};
use relume_pipeline::demux::BasisSet;
use relume_pipeline::image::{Image, Layout};
use relume_pipeline::run::{StepOutput, StepProcessor};
use relume_pipeline::sink::AttrValue;
use relume_pipeline::source::BoxError;
use std::sync::{Arc, Mutex};

/// Controls shared with a live control server (or a test): the edits in force, a pause switch,
/// and the last step's fit for status reports. The processor reads them once per step, so a change
/// takes effect from the next step on.
#[derive(Default)]
pub struct LiveControls {
    /// Replaces the run file's edit track when set.
    pub edits: std::sync::RwLock<Option<crate::edits::EditTrack>>,
    /// While set, workers hold the current step (the source is back-pressured in offline runs).
    pub paused: std::sync::atomic::AtomicBool,
    /// The most recent step's time, weights and edited energies.
    pub last: Mutex<Option<StepReport>>,
    /// An extra EM yaw (degrees about +Y) applied after the run's own rotation, from the next
    /// time-grid point the weight track computes on (the offline smoother's precomputed grid
    /// ignores it).
    pub yaw_override: std::sync::RwLock<Option<f64>>,
    /// Called with every relit frame (e.g. a preview); must be cheap (it runs on a worker).
    pub on_frame: std::sync::RwLock<Option<FrameHook>>,
    /// The running pipeline's metrics (whole run and the last second), for status reports.
    pub metrics: relume_pipeline::metrics::MetricsHandle,
    /// What a studio capture or a GenICam camera met so far (decoded frames, losses by kind,
    /// saturation), set by the run when its source keeps such statistics.
    pub capture: std::sync::RwLock<Option<relume_ingest::StatsHandle>>,
}

/// A per-frame callback: step number and the relit image.
pub type FrameHook = Arc<dyn Fn(u64, &Image<f32>) + Send + Sync>;

impl std::fmt::Debug for LiveControls {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LiveControls")
            .field("paused", &self.paused)
            .field("yaw_override", &self.yaw_override)
            .field(
                "on_frame",
                &self.on_frame.read().map(|h| h.is_some()).unwrap_or(false),
            )
            .finish_non_exhaustive()
    }
}

/// What the processor reports about a step.
#[derive(Clone, Debug, serde::Serialize)]
pub struct StepReport {
    pub step: u64,
    pub t: f64,
    pub weights: Vec<f64>,
    pub energies: Vec<[f64; 3]>,
    pub rotation: [f64; 4],
}

/// The relight stage: per step, the track's fit, edited, turned into coefficients and applied to
/// the basis set's frames.
pub struct RelumeProcessor {
    pub track: WeightTrack,
    pub conditions: usize,
    pub plan: RelightPlan,
    pub lights: Vec<crate::lights::LocalLight>,
    pub edits: crate::edits::EditTrack,
    pub width_options: crate::edits::WidthOptions,
    pub controls: Arc<LiveControls>,
    /// Motion compensation (`[motion] compensate = "tracking"`).
    pub motion: Option<super::compensate::Compensator>,
    /// `[output] detail_form`: relight the 4:2:0 detail form for a `y4m420:` sink.
    pub detail_form: bool,
    /// `[camera] exposure`: condition `k`'s frames are at `exposure[k]` times their light, so
    /// its coefficient (and its calibration photograph) is divided by it.
    pub exposure: Option<Vec<f32>>,
    /// A studio capture's decode accounting (saturated pixels per frame), shared with its source.
    pub ingest: Option<relume_ingest::StatsHandle>,
}

impl RelumeProcessor {
    /// The per-photograph coefficients of a fit, with the conditions' exposures undone.
    pub(super) fn coefficients(
        &self,
        sh: &[[f64; 3]],
        energies: &[[f64; 3]],
        x: &[f64],
        has_sh: bool,
    ) -> Vec<[f32; 3]> {
        let mut coefs = self.plan.coefficients(sh, energies, x, has_sh);
        if let Some(e) = &self.exposure {
            for (c, &e) in coefs.iter_mut().zip(e) {
                for v in c {
                    *v /= e;
                }
            }
        }
        coefs
    }

    /// Calibrates the joint fit on the step's photographs, at exposure 1.
    fn calibrate_on(&self, set: &BasisSet, plane: usize) -> Result<(), BoxError> {
        // At exposure 1: each photograph divided by its condition's exposure.
        let scaled: Vec<Vec<half::f16>> = set
            .frames
            .iter()
            .enumerate()
            .filter(|_| self.exposure.is_some())
            .map(|(k, f)| {
                let mut v = f.data().to_vec();
                scale_f16(&mut v, 1.0 / self.exposure_of(k));
                v
            })
            .collect();
        let photos: Vec<&[half::f16]> = if scaled.is_empty() {
            set.frames.iter().map(|f| f.data()).collect()
        } else {
            scaled.iter().map(Vec::as_slice).collect()
        };
        self.track
            .calibrate(&photos, plane)
            .map_err(|e| format!("step {}: {e}", set.step).into())
    }

    /// The photographs the step's width edits replace, `(condition, planar image)`, at their
    /// conditions' exposures; none without width edits.
    fn width_replacements(
        &self,
        set: &BasisSet,
        edits: &crate::edits::EditSet,
        width: usize,
        height: usize,
    ) -> Result<Vec<(usize, Vec<half::f16>)>, BoxError> {
        let plane = width * height;
        let mut replaced = Vec::new();
        if edits
            .width_edits(&self.lights)
            .map_err(|e| format!("step {}: {e}", set.step))?
            .is_empty()
        {
            return Ok(replaced);
        }
        let photos = crate::relight::BasisPhotos {
            width,
            height,
            // At exposure 1, so the width edit mixes photographs of one exposure.
            photos: set
                .frames
                .iter()
                .enumerate()
                .map(|(k, f)| {
                    let mut v = planar_to_interleaved(f.data(), plane);
                    scale_f16(&mut v, 1.0 / self.exposure_of(k));
                    crate::relight::PhotoData::F16(v)
                })
                .collect(),
        };
        let r = edits
            .apply_width(&photos, &self.plan, &self.lights, &self.width_options)
            .map_err(|e| format!("step {}: {e}", set.step))?;
        for (j, img) in &r.images {
            // Back at its condition's exposure, which its coefficient divides out.
            let mut v = interleaved_to_planar(img, plane);
            scale_f16(&mut v, self.exposure_of(*j));
            replaced.push((*j, v));
        }
        Ok(replaced)
    }

    /// `relume.saturatedPixels`: the saturated pixels of the step's photographs (a studio
    /// capture's, summed over the photographs). The relit frame is flagged, not masked: at those
    /// pixels it is a lower bound. `None` for other sources.
    pub(super) fn saturation_attribute(&self, set: &BasisSet) -> Option<(String, AttrValue)> {
        let stats = self.ingest.as_ref()?;
        let s = stats
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        let n: u64 = set.indices.iter().map(|&i| s.saturated_at(i)).sum();
        Some(("relume.saturatedPixels".into(), AttrValue::Float(n as f32)))
    }

    /// The exposure of condition `k` (1 without `[camera] exposure`).
    fn exposure_of(&self, k: usize) -> f32 {
        self.exposure.as_ref().map_or(1.0, |e| e[k])
    }

    /// The edits in force at `t` (live controls first, then the run's track).
    fn edits_at(&self, t: f64) -> crate::edits::EditSet {
        let live = self
            .controls
            .edits
            .read()
            .unwrap_or_else(|e| e.into_inner());
        match &*live {
            Some(tr) => tr.at(t),
            None => self.edits.at(t),
        }
    }
}

/// Multiplies every sample by `k` (nothing when `k` is 1).
fn scale_f16(v: &mut [half::f16], k: f32) {
    if k != 1.0 {
        for x in v {
            *x = half::f16::from_f32(x.to_f32() * k);
        }
    }
}

fn planar_to_interleaved(f: &[half::f16], plane: usize) -> Vec<half::f16> {
    let mut v = Vec::with_capacity(plane * 3);
    for i in 0..plane {
        v.push(f[i]);
        v.push(f[plane + i]);
        v.push(f[2 * plane + i]);
    }
    v
}

fn interleaved_to_planar(p: &crate::relight::PhotoData, plane: usize) -> Vec<half::f16> {
    let mut v = vec![half::f16::ZERO; plane * 3];
    for i in 0..plane {
        for ch in 0..3 {
            let x = match p {
                crate::relight::PhotoData::F32(d) => {
                    half::f16::from_f32(d[3 * i + ch].min(65504.0))
                }
                crate::relight::PhotoData::F16(d) => d[3 * i + ch],
            };
            v[ch * plane + i] = x;
        }
    }
    v
}

impl StepProcessor for RelumeProcessor {
    // The 4:2:0 detail-form path lives in `ycc_stage.rs`.
    fn ycc420_support(&self) -> Result<(), String> {
        self.ycc420_support_impl()
    }
    fn process_ycc420(
        &self,
        set: &BasisSet,
        enc: &relume_pipeline::sink::Encode8,
        out: &mut Vec<u8>,
    ) -> Result<relume_pipeline::run::Ycc420Step, BoxError> {
        self.process_ycc420_impl(set, enc, out)
    }

    fn process(&self, set: &BasisSet, out: &mut Image<f32>) -> Result<StepOutput, BoxError> {
        while self
            .controls
            .paused
            .load(std::sync::atomic::Ordering::Relaxed)
        {
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        let yaw = *self
            .controls
            .yaw_override
            .read()
            .unwrap_or_else(|e| e.into_inner());
        if set.frames.len() != self.conditions {
            return Err(format!(
                "step {}: {} frames, expected {}",
                set.step,
                set.frames.len(),
                self.conditions
            )
            .into());
        }
        if self.track.needs_calibration() {
            // A camera's joint fit: calibrated on the first step to get here (a recording's is
            // calibrated before the run, see `basis::calibration_photographs`).
            self.calibrate_on(set, out.width() * out.height())?;
        }
        let p = self.track.at(set.timestamp, yaw);
        let has_sh = self.track.basis().config.sh_order.is_some();
        let mut x = p.weights.clone();
        let mut energies = p.energies.clone();
        let edits = self.edits_at(set.timestamp);
        edits
            .apply_to_fit(&self.lights, &mut x, &mut energies, has_sh)
            .map_err(|e| format!("step {}: {e}", set.step))?;
        let coefs = self.coefficients(&p.sh, &energies, &x, has_sh);
        let plane = out.width() * out.height();
        for f in &set.frames {
            if f.layout() != Layout::Planar || out.layout() != Layout::Planar {
                return Err(format!("step {}: relume relights planar frames", set.step).into());
            }
        }
        // Width edits replace the edited lights' photographs (per-pixel work only then).
        let replaced = self.width_replacements(set, &edits, out.width(), out.height())?;
        let inputs: Vec<&[half::f16]> = set
            .frames
            .iter()
            .enumerate()
            .map(|(j, f)| {
                replaced
                    .iter()
                    .find(|(k, _)| *k == j)
                    .map_or(f.data(), |(_, v)| v.as_slice())
            })
            .collect();
        let warp = match &self.motion {
            Some(m) => m.relight(
                set,
                &inputs,
                &coefs,
                out.width(),
                out.height(),
                out.data_mut(),
            )?,
            None => None,
        };
        if warp.is_none() {
            relight_planar_f16(&inputs, &coefs, plane, out.data_mut())
                .map_err(|e| format!("step {}: {e}", set.step))?;
        }
        if let Some(hook) = &*self
            .controls
            .on_frame
            .read()
            .unwrap_or_else(|e| e.into_inner())
        {
            hook(set.step, out);
        }
        if let Ok(mut l) = self.controls.last.lock() {
            if l.as_ref().is_none_or(|r| r.step <= set.step) {
                *l = Some(StepReport {
                    step: set.step,
                    t: p.t,
                    weights: x.clone(),
                    energies: energies.clone(),
                    rotation: p.rotation,
                });
            }
        }
        let mut attributes = step_attributes(&x, &p, &edits);
        attributes.extend(self.saturation_attribute(set));
        if let Some(w) = warp {
            attributes.extend(super::compensate::attributes(&w));
        }
        Ok(StepOutput { attributes })
    }
}

/// The attributes every relit frame carries: the fit's weights, the EM's rotation and index, the
/// fit's time and the edits in force.
pub(super) fn step_attributes(
    x: &[f64],
    p: &super::track::TrackPoint,
    edits: &crate::edits::EditSet,
) -> Vec<(String, AttrValue)> {
    vec![
        (
            "relume.weights".into(),
            AttrValue::FloatVec(x.iter().map(|&v| v as f32).collect()),
        ),
        (
            "relume.emRotation".into(),
            AttrValue::FloatVec(p.rotation.iter().map(|&v| v as f32).collect()),
        ),
        ("relume.emIndex".into(), AttrValue::Float(p.em_index as f32)),
        ("relume.fitTime".into(), AttrValue::Float(p.t as f32)),
        (
            "relume.edits".into(),
            AttrValue::Text(
                edits
                    .edits
                    .iter()
                    .map(|e| e.to_string())
                    .collect::<Vec<_>>()
                    .join(";"),
            ),
        ),
    ]
}
