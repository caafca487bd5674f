//! `relume process RUN.toml --plan PLAN/ --chunk i`: one chunk of a plan. It replays the chunk's
//! recording positions (warm-up included), relights only the steps of its range with the plan's
//! weights (never refitted), writes each step's EXR atomically under the sequence's step number,
//! skips the steps an earlier run wrote (each verified by decoding it), and records its
//! accounting in `PLAN/chunk-i.json`.

use super::{
    digest, hex_f64, load_plan, record_path, to_json, track_io, write_atomic, ChunkDesc,
    ChunkFrames, ChunkRecord, ChunkStatus, ChunkSteps, PlanFile, PLAN_FORMAT,
};
use crate::process::config::{RunFile, RunModeCfg};
use crate::process::plan::{Custom, RunPlan};
use crate::process::track::replay_track;
use crate::process::{Overrides, TrackPoint};
use anyhow::{anyhow, bail, ensure, Context, Result};
use relume_pipeline::run::StopFlag;
use relume_pipeline::sink::{sequence_file_name, OutputFrame, Sink, SinkError};
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

/// The chunk's sink: renumbers its steps into the sequence's and writes only its range. Every
/// other step of its demuxer (warm-up, tail) and every step already on disk is reported
/// completed, so the runtime neither relights nor writes it.
struct ChunkSink {
    inner: Box<dyn Sink>,
    offset: i64,
    range: [u64; 2],
    completed: BTreeSet<u64>,
    written: Arc<AtomicU64>,
}

impl Sink for ChunkSink {
    fn write(&mut self, f: &OutputFrame<'_>) -> Result<(), SinkError> {
        let g = f.step as i64 + self.offset;
        if g < self.range[0] as i64 || g >= self.range[1] as i64 {
            return Ok(()); // never asked for: outside steps are in `completed`
        }
        self.inner.write(&OutputFrame {
            step: g as u64,
            ..*f
        })?;
        self.written.fetch_add(1, Ordering::Relaxed);
        Ok(())
    }
    fn finish(&mut self) -> Result<(), SinkError> {
        self.inner.finish()
    }
    fn completed_steps(&self) -> BTreeSet<u64> {
        self.completed.clone()
    }
}

/// The step file of `g` (the plan's EXR sequence).
pub(crate) fn step_file(plan: &PlanFile, g: u64) -> PathBuf {
    plan.sink_dir
        .join(sequence_file_name(&plan.sink_name, g, "exr"))
}

/// Whether `path` is a whole EXR of `size` (it decodes: a ZIP/PIZ block that does not inflate, a
/// short file or a wrong size fails).
fn verified(path: &Path, size: (usize, usize)) -> bool {
    exr::prelude::read_all_flat_layers_from_file(path).is_ok_and(|img| {
        img.layer_data.len() == 1 && {
            let s = img.layer_data[0].size;
            (s.0, s.1) == size
        }
    })
}

/// The plan's weight track, checked against its digest.
fn load_track(dir: &Path, plan: &PlanFile) -> Result<Vec<TrackPoint>> {
    let path = dir.join(&plan.track.file);
    let b = std::fs::read(&path).with_context(|| format!("{}", path.display()))?;
    ensure!(
        digest(&b) == plan.track.digest,
        "{}: digest {} is not the plan's {} (a changed or truncated track; make the plan again)",
        path.display(),
        digest(&b),
        plan.track.digest
    );
    let points = track_io::decode(&path, &b)?;
    ensure!(
        points.len() as u64 == plan.track.points,
        "{}: point count",
        path.display()
    );
    Ok(points)
}

/// Runs chunk `i` of the plan in `plan_dir` and writes `chunk-i.json`.
///
/// # Errors
/// A plan made from another run file, a bad chunk number, a run error, a stop before the range
/// was complete (the record says `stopped`), steps missing at the end. The record is written in
/// every case the plan could be read.
pub fn run_chunk(
    run_path: &Path,
    plan_dir: &Path,
    i: usize,
    ov: &Overrides,
    stop: StopFlag,
) -> Result<ChunkRecord> {
    let (plan, plan_digest) = load_plan(plan_dir)?;
    let Some(c) = plan.chunks.get(i).cloned() else {
        bail!(
            "--chunk {i}: the plan has {} chunks (0..={})",
            plan.chunks.len(),
            plan.chunks.len().saturating_sub(1)
        );
    };
    let bytes = std::fs::read(run_path).with_context(|| format!("{}", run_path.display()))?;
    ensure!(
        digest(&bytes) == plan.run_digest,
        "{}: not the run file the plan was made from ({}); make the plan again",
        run_path.display(),
        plan.run.display()
    );
    let points = load_track(plan_dir, &plan)?;
    let run = RunFile::load(run_path)?;
    let mut rec = ChunkRecord {
        format: PLAN_FORMAT,
        chunk: i,
        plan_digest,
        status: ChunkStatus::Failed,
        error: None,
        steps: ChunkSteps {
            range: c.steps,
            time_steps: c.steps[1] - c.steps[0],
            skipped: c.skipped,
            outside: c.local_steps - (c.steps[1] - c.steps[0]),
            ..Default::default()
        },
        frames: ChunkFrames {
            owned: c.owned,
            ..Default::default()
        },
    };
    let result = execute(&run, run_path, ov, &plan, &c, points, stop, &mut rec);
    if let Err(e) = &result {
        rec.error = Some(format!("{e:#}"));
    }
    write_atomic(&record_path(plan_dir, i), &to_json(&rec))?;
    result.map(|()| rec)
}

/// Steps of the range already on disk and whole.
fn on_disk(plan: &PlanFile, c: &ChunkDesc, size: (usize, usize)) -> BTreeSet<u64> {
    let skipped: BTreeSet<u64> = plan.skipped_steps.iter().copied().collect();
    (c.steps[0]..c.steps[1])
        .filter(|g| !skipped.contains(g) && verified(&step_file(plan, *g), size))
        .collect()
}

#[allow(clippy::too_many_arguments)]
fn execute(
    run: &RunFile,
    run_path: &Path,
    ov: &Overrides,
    plan: &PlanFile,
    c: &ChunkDesc,
    points: Vec<TrackPoint>,
    stop: StopFlag,
    rec: &mut ChunkRecord,
) -> Result<()> {
    let dir = match run.source_spec() {
        crate::process::SourceSpec::Recording { dir, .. } => dir,
        _ => bail!("a plan's chunks replay a recording"),
    };
    let m = relume_pipeline::recording::Recording::open(&dir)?
        .manifest()
        .clone();
    let size = (m.width as usize, m.height as usize);
    let done = on_disk(plan, c, size);
    rec.steps.resumed = done.len() as u64;
    let n = c.steps[1] - c.steps[0];
    if done.len() as u64 + c.skipped == n {
        // Every step is on disk: nothing to read.
        rec.status = ChunkStatus::Complete;
        return Ok(());
    }
    let completed: BTreeSet<u64> = (0..c.local_steps)
        .filter(|&l| {
            let g = l as i64 + c.step_offset;
            g < c.steps[0] as i64 || g >= c.steps[1] as i64 || done.contains(&(g as u64))
        })
        .collect();
    let written = Arc::new(AtomicU64::new(0));
    let (t0, dt) = (hex_f64(&plan.track.t0), hex_f64(&plan.track.dt));
    let sink_spec = plan.sink.clone();
    let custom = Custom {
        range: Some((c.frames[0] as usize, c.frames[1] as usize)),
        track: Some(Box::new(move |w| {
            ensure!(
                w.run.output.mode == RunModeCfg::Offline,
                "a chunk runs in mode = \"offline\""
            );
            ensure!(
                w.run.output.sink.to_string() == sink_spec,
                "[output] sink = \"{}\", the plan writes \"{sink_spec}\"",
                w.run.output.sink
            );
            ensure!(
                Some(w.t0) == t0 && Some(w.dt) == dt,
                "the run's time grid is not the plan's"
            );
            replay_track(&w.run, &w.cb, w.dt, w.t0, points)
        })),
        sink: Some(Box::new({
            let written = written.clone();
            move |inner| -> Box<dyn Sink> {
                Box::new(ChunkSink {
                    inner,
                    offset: c.step_offset,
                    range: c.steps,
                    completed,
                    written,
                })
            }
        })),
    };
    let outcome = RunPlan::build_with(run.clone(), run_path, ov, custom)?.execute(stop);
    rec.steps.written = written.load(Ordering::Relaxed);
    let out = outcome?;
    let s = &out.summary;
    rec.frames.read = s.input_frames;
    rec.frames.used = s.used_frames;
    rec.frames.dropped = s.dropped_frames;
    rec.frames.rejected = s.rejected_frames;
    s.check_accounting().context("chunk run accounting")?;
    if s.stopped_early {
        rec.status = ChunkStatus::Stopped;
        return Err(anyhow!(
            "chunk {}: stopped after writing {} of {} steps; run it again to finish",
            c.index,
            rec.steps.written,
            n - rec.steps.resumed - c.skipped
        ));
    }
    ensure!(
        s.time_steps == c.local_steps,
        "chunk {}: the demuxer made {} steps, the plan {} (the recording changed? make the plan again)",
        c.index,
        s.time_steps,
        c.local_steps
    );
    let st = &rec.steps;
    ensure!(
        st.written + st.resumed + st.skipped == st.time_steps,
        "chunk {}: {} written + {} resumed + {} skipped != {} steps",
        c.index,
        st.written,
        st.resumed,
        st.skipped,
        st.time_steps
    );
    rec.status = ChunkStatus::Complete;
    Ok(())
}
