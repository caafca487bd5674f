//! The relight stage on the 4:2:0 detail-form path: for a sink that writes Y'CbCr
//! 4:2:0 (Y4M `C420jpeg`), the runtime converts every arriving frame once to its detail form
//! (full-resolution linear luma + 2×2 block means, `relume_pipeline::image::DetailForm`), and this
//! stage relights a step from those forms fused with the display transform and the 8-bit encode
//! (`relight::ycc::relight_encode_420_views`, 16-row bands, no full-frame f32 image).
//!
//! The step's fit, edits and attributes are the RGB stage's (`processor.rs`). A run with motion
//! compensation (`[motion]`) takes the RGB path (the warp is of RGB photographs). A step declines the
//! path (and the runtime relights it in RGB, counted in the summary) when width edits are in force
//! (they replace photographs with per-pixel RGB work) or a frame hook (the control server's
//! preview) wants the RGB frame. Its error against the RGB path is the detail form's, stated in
//! the report's throughput section and bounded in `tests/process/detail_form_y4m420.rs`.
//!
//! [`build_and_run_rgb`] runs a run file on the RGB path whatever its sink, the same-run baseline
//! of `benches/pipeline_e2e.rs` and the reference of the end-to-end test.

use super::{RelumeProcessor, RunOutcome, StepReport};
use crate::relight::ycc::relight_encode_420_views;
use anyhow::Result;
use relume_pipeline::demux::BasisSet;
use relume_pipeline::run::{StepOutput, StopFlag, Ycc420Step};
use relume_pipeline::sink::{Encode8, OutputFrame, Sink, SinkError};
use relume_pipeline::source::BoxError;
use std::collections::BTreeSet;
use std::path::Path;

impl RelumeProcessor {
    /// [`relume_pipeline::run::StepProcessor::ycc420_support`]: the relume stage can relight the
    /// form unless a frame hook is set when the run starts (every step would decline, and the
    /// conversions would be wasted); steps that cannot decline one by one.
    pub(super) fn ycc420_support_impl(&self) -> Result<(), String> {
        if self.conditions == 0 {
            return Err("no conditions".into());
        }
        if !self.detail_form {
            return Err("[output] detail_form = false".into());
        }
        if self.motion.is_some() {
            return Err("motion compensation ([motion]) warps the RGB photographs".into());
        }
        let hook = self
            .controls
            .on_frame
            .read()
            .unwrap_or_else(|e| e.into_inner());
        if hook.is_some() {
            return Err("a frame hook (the control server's preview) takes the RGB frame".into());
        }
        Ok(())
    }

    /// [`relume_pipeline::run::StepProcessor::process_ycc420`].
    pub(super) fn process_ycc420_impl(
        &self,
        set: &BasisSet,
        enc: &Encode8,
        out: &mut Vec<u8>,
    ) -> Result<Ycc420Step, BoxError> {
        let c = &self.controls;
        if c.on_frame
            .read()
            .unwrap_or_else(|e| e.into_inner())
            .is_some()
        {
            return Ok(Ycc420Step::NeedsRgb(
                "a frame hook (the control server's preview) takes the RGB frame".into(),
            ));
        }
        while c.paused.load(std::sync::atomic::Ordering::Relaxed) {
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        let edits = match &*c.edits.read().unwrap_or_else(|e| e.into_inner()) {
            Some(tr) => tr.at(set.timestamp),
            None => self.edits.at(set.timestamp),
        };
        let err =
            |e: &dyn std::fmt::Display| -> BoxError { format!("step {}: {e}", set.step).into() };
        if !edits
            .width_edits(&self.lights)
            .map_err(|e| err(&e))?
            .is_empty()
        {
            return Ok(Ycc420Step::NeedsRgb(
                "width edits need the RGB photographs".into(),
            ));
        }
        if set.frames.len() != self.conditions {
            return Err(err(&format!(
                "{} frames, expected {}",
                set.frames.len(),
                self.conditions
            )));
        }
        let forms: Vec<_> = set.frames.iter().filter_map(|f| f.detail()).collect();
        let Some(first) = forms.first().filter(|_| forms.len() == set.frames.len()) else {
            return Ok(Ycc420Step::NeedsRgb("a frame has no detail form".into()));
        };
        let (w, h) = (first.width, first.height);
        if forms.iter().any(|d| (d.width, d.height) != (w, h)) {
            return Err(err(&"frames of different sizes"));
        }
        if self.track.needs_calibration() {
            return Ok(Ycc420Step::NeedsRgb(
                "the joint fit calibrates on the first step's full photographs".into(),
            ));
        }
        let yaw = *c.yaw_override.read().unwrap_or_else(|e| e.into_inner());
        let p = self.track.at(set.timestamp, yaw);
        let has_sh = self.track.basis().config.sh_order.is_some();
        let (mut x, mut energies) = (p.weights.clone(), p.energies.clone());
        edits
            .apply_to_fit(&self.lights, &mut x, &mut energies, has_sh)
            .map_err(|e| err(&e))?;
        let coefs = self.coefficients(&p.sh, &energies, &x, has_sh);
        let luma: Vec<&[half::f16]> = forms.iter().map(|d| d.luma.as_slice()).collect();
        let low: Vec<&[half::f16]> = forms.iter().map(|d| d.low.as_slice()).collect();
        relight_encode_420_views(w, h, &luma, &low, &coefs, enc, out);
        if let Ok(mut l) = c.last.lock() {
            if l.as_ref().is_none_or(|r| r.step <= set.step) {
                *l = Some(StepReport {
                    step: set.step,
                    t: p.t,
                    weights: x.clone(),
                    energies,
                    rotation: p.rotation,
                });
            }
        }
        // The RGB stage's attributes (processor.rs), in the same order.
        Ok(Ycc420Step::Encoded(StepOutput {
            attributes: {
                let mut a = super::processor::step_attributes(&x, &p, &edits);
                a.extend(self.saturation_attribute(set));
                a
            },
        }))
    }
}

/// A sink that hides the 4:2:0 path of the sink it wraps, so a run relights in RGB.
struct RgbOnly(Box<dyn Sink>);

impl Sink for RgbOnly {
    fn write(&mut self, frame: &OutputFrame<'_>) -> Result<(), SinkError> {
        self.0.write(frame)
    }
    fn finish(&mut self) -> Result<(), SinkError> {
        self.0.finish()
    }
    fn completed_steps(&self) -> BTreeSet<u64> {
        self.0.completed_steps()
    }
}

/// [`super::build_and_run`] on the RGB path (f32 frame, then the sink's own encode) whatever the
/// sink: the baseline the 4:2:0 detail-form path is measured and checked against.
///
/// # Errors
/// As [`super::build_and_run`].
pub fn build_and_run_rgb(
    run: super::RunFile,
    path: &Path,
    ov: &super::Overrides,
    stop: StopFlag,
) -> Result<RunOutcome> {
    let custom = super::plan::Custom {
        sink: Some(Box::new(|s| Box::new(RgbOnly(s)) as Box<dyn Sink>)),
        ..Default::default()
    };
    super::RunPlan::build_with(run, path, ov, custom)?.execute(stop)
}
