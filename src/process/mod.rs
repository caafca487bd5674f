//! `relume process RUN.toml`: the product's main job. A run file ([`config`]) is read into typed
//! settings, a [`RunPlan`] ([`plan`]) validates it against the capture and wires — in exactly one
//! place — a source, the demuxer, the relight processor ([`processor`]) and a sink, and hands them
//! to the `relume-pipeline` runtime.
//!
//! The weights of every time step come from a [`WeightTrack`] ([`track`]): the fit is defined on
//! the EM alone, so it is computed on a fixed time grid in time order, whatever order the relight
//! workers finish in.

pub mod basis;
mod capture;
pub mod chunk;
pub mod compensate;
pub mod config;
mod device;
mod genicam;
pub mod plan;
pub mod probe;
pub mod processor;
pub mod progress;
pub mod track;
mod ycc_stage;

pub use basis::CaptureBasis;
pub use config::{
    Assembly, BasisCfg, DemuxCfg, DeviceSpec, EnvCfg, FitCfg, FormCfg, GapCfg, GapsCfg, OutputCfg,
    PhaseCfg, PixelFormat, RunFile, RunFileError, RunModeCfg, SequenceEntry, SourceCfg, SourceSpec,
    Temporal,
};
pub use plan::{RunPlan, Schedule};
pub use processor::{FrameHook, LiveControls, RelumeProcessor, StepReport};
pub use track::{weight_track, TrackPoint, WeightTrack};
pub use ycc_stage::build_and_run_rgb;

use anyhow::{Context, Result};
use relume_pipeline::run::{RunSummary, StopFlag};
use relume_pipeline::sink::SinkSpec;
use std::path::Path;
use std::sync::Arc;

/// Command-line overrides of a run file (already parsed: a bad value fails in the argument parser).
#[derive(Clone, Debug, Default)]
pub struct Overrides {
    pub sink: Option<SinkSpec>,
    pub realtime: bool,
    pub mode: Option<RunModeCfg>,
    pub lambda: Option<f64>,
    pub temporal: Option<Temporal>,
    /// `--edit SPEC` (static edits added after the run file's).
    pub edits: Vec<String>,
    /// `--resume`: skip the steps an earlier, interrupted run already wrote (`[output] resume`).
    pub resume: bool,
    /// Live controls shared with a control server.
    pub controls: Option<Arc<LiveControls>>,
}

/// What a run reports.
pub struct RunOutcome {
    pub summary: RunSummary,
    /// Grid points the weight track computed.
    pub steps_in_track: usize,
    /// Motion compensation's counts (`[motion] compensate = "tracking"`).
    pub motion: Option<compensate::CompensationTotals>,
    /// A studio capture's decode accounting: frames missing or undecodable, saturated pixels.
    pub ingest: Option<relume_ingest::IngestStats>,
}

impl RunOutcome {
    /// Why the run wrote no frame, in one line a user can act on; `None` if it wrote any.
    #[must_use]
    pub fn why_no_output(&self) -> Option<String> {
        let s = &self.summary;
        // Steps an earlier run already wrote (`resume`) count as written: a rerun of a complete
        // run has nothing to do, and succeeds.
        if s.output_frames + s.step_skips.resumed > 0 {
            return None;
        }
        // Stopped (SIGINT, SIGTERM, the control page) before the first step: what was asked.
        if s.stopped_early {
            return None;
        }
        let d = &s.demux;
        Some(if s.input_frames == 0 {
            "the source delivered no frame".into()
        } else if d.locks == 0 && d.unlocked > 0 {
            format!(
                "phase lock never acquired after {} frames: no phase of the schedule matched the frames' brightness ({} frames unlocked); check [basis] conditions and the tracking period against the capture",
                s.input_frames, d.unlocked
            )
        } else if s.time_steps == 0 {
            format!(
                "{} frames formed no complete basis set ({} rejected, {} dropped)",
                s.input_frames, s.rejected_frames, s.dropped_frames
            )
        } else {
            format!(
                "all {} time steps were skipped ({:?})",
                s.time_steps, s.step_skips
            )
        })
    }
}

/// Builds the run ([`RunPlan::build`]) and executes it.
///
/// # Errors
/// See [`RunPlan::build`] and [`RunPlan::execute`].
pub fn build_and_run(
    run: RunFile,
    path: &Path,
    ov: &Overrides,
    stop: StopFlag,
) -> Result<RunOutcome> {
    RunPlan::build(run, path, ov)?.execute(stop)
}

/// The run's edits, keyframed: the edit file's, the run file's `[[edits]]`, then `--edit`. Every
/// edit is checked to resolve (a light name that does not exist fails before the run starts).
fn edit_track(
    run: &RunFile,
    path: &Path,
    ov: &Overrides,
    cb: &CaptureBasis,
) -> Result<crate::edits::EditTrack> {
    let mut keyed: Vec<(f64, crate::edits::Edit)> = Vec::new();
    if let Some(f) = &run.edit_file {
        let ef = crate::edits::EditFile::load(f)?;
        keyed.extend(ef.edits.into_iter().map(|k| (k.t.unwrap_or(0.0), k.edit)));
    }
    for (i, e) in run.edits.iter().enumerate() {
        let edit = e
            .to_edit()
            .map_err(|m| anyhow::anyhow!("{}: edits[{i}]: {m}", path.display()))?;
        keyed.push((e.t.unwrap_or(0.0), edit));
    }
    for s in &ov.edits {
        keyed.push((
            0.0,
            crate::edits::parse_edit_spec(s).with_context(|| format!("--edit {s}"))?,
        ));
    }
    let lights = &cb.set.lights;
    // Check every edit resolves (a light name that does not exist fails before the run starts).
    for (_, e) in &keyed {
        let mut x = vec![1.0; cb.fit_basis.num_weights()];
        let mut en = vec![[1.0; 3]; lights.len()];
        crate::edits::EditSet::new(vec![e.clone()])
            .apply_to_fit(lights, &mut x, &mut en, cb.fit_basis.sh_order.is_some())
            .with_context(|| format!("{}: edit `{e}`", path.display()))?;
    }
    Ok(crate::edits::EditTrack::new(keyed))
}

/// A readable end-of-run summary.
#[must_use]
pub fn summary_table(s: &RunSummary) -> String {
    let mut o = String::new();
    o.push_str(&format!(
        "frames: input {} = used {} + dropped {} + rejected {}\nsteps: {} time steps, {} written, {} skipped{}\n",
        s.input_frames,
        s.used_frames,
        s.dropped_frames,
        s.rejected_frames,
        s.time_steps,
        s.output_frames,
        s.skipped_steps,
        if s.stopped_early { " (stopped early)" } else { "" }
    ));
    o.push_str(&format!(
        "{}\n",
        serde_json::to_string(&s.metrics).unwrap_or_default()
    ));
    o
}
