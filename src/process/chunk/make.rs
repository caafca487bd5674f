//! `relume plan RUN.toml --chunks K --out PLAN/`: one demux of the whole recording (the phase lock
//! over the whole sequence) numbers every step; the weight track is computed once over that
//! sequence; the steps are cut into K ranges, and each range's chunk is dry-run on the frames it
//! will read, growing its warm-up until its demuxer makes exactly the sequence's steps.

use super::{
    digest, f64_hex, to_json, track_io, write_atomic, ChunkDesc, PlanFile, Totals, TrackHeader,
    PLAN_FORMAT,
};
use crate::process::config::{RunFile, RunModeCfg, SourceSpec};
use crate::process::plan::{wire, Wiring};
use crate::process::{weight_track, Overrides};
use anyhow::{bail, ensure, Context, Result};
use relume_pipeline::demux::{DemuxConfig, DemuxEvent, DemuxStats, Demuxer};
use relume_pipeline::recording::Recording;
use relume_pipeline::sink::SinkSpec;
use relume_pipeline::source::Source;
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;

/// Options of `relume plan`.
#[derive(Clone, Debug)]
pub struct PlanOptions {
    /// K, the number of chunks (at most the number of steps).
    pub chunks: usize,
    /// Frames of warm-up to try first (default: a few schedule periods); a chunk that needs more
    /// gets more.
    pub warmup: Option<u64>,
}

/// What identifies a step: a fingerprint of its basis set (frame indices, reuse flags, timestamp,
/// fresh frames) or of its skip, and the capture indices of the frames it uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct StepKey {
    fp: u64,
    frames: Option<(u64, u64)>,
}

/// A demux of a source's frames, without relighting.
struct DryRun {
    steps: Vec<StepKey>,
    stats: DemuxStats,
    input: u64,
}

fn fnv(h: &mut u64, x: u64) {
    for b in x.to_le_bytes() {
        *h ^= u64::from(b);
        *h = h.wrapping_mul(0x0100_0000_01b3);
    }
}

fn key(ev: &DemuxEvent) -> (u64, StepKey) {
    let mut h = 0xcbf2_9ce4_8422_2325;
    match ev {
        DemuxEvent::Step(s) => {
            fnv(&mut h, s.timestamp.to_bits());
            fnv(&mut h, u64::from(s.fresh));
            for (i, r) in s.indices.iter().zip(&s.reused) {
                fnv(&mut h, *i);
                fnv(&mut h, u64::from(*r));
            }
            let lo = s.indices.iter().copied().min().unwrap_or(0);
            let hi = s.indices.iter().copied().max().unwrap_or(0);
            (
                s.step,
                StepKey {
                    fp: h,
                    frames: Some((lo, hi)),
                },
            )
        }
        DemuxEvent::Skipped {
            step,
            fresh,
            reason,
        } => {
            fnv(&mut h, u64::MAX);
            fnv(&mut h, u64::from(*fresh));
            fnv(&mut h, *reason as u64);
            (
                *step,
                StepKey {
                    fp: h,
                    frames: None,
                },
            )
        }
    }
}

fn dry_run(mut source: Box<dyn Source>, cfg: &DemuxConfig) -> Result<DryRun> {
    let mut d = Demuxer::new(cfg.clone())?;
    let mut events = Vec::new();
    let mut steps = BTreeMap::new();
    let mut input = 0u64;
    while let Some((meta, frame)) = source.next_frame()? {
        input += 1;
        d.push(meta, Arc::new(frame), &mut events);
        steps.extend(events.drain(..).map(|e| key(&e)));
    }
    d.finish(&mut events);
    steps.extend(events.drain(..).map(|e| key(&e)));
    ensure!(
        steps.keys().copied().eq(0..steps.len() as u64),
        "the demuxer's step numbers are not consecutive from 0"
    );
    Ok(DryRun {
        steps: steps.into_values().collect(),
        stats: *d.stats(),
        input,
    })
}

/// The offset `global − local` under which the chunk's steps equal the sequence's on `s0..s1`.
fn match_chunk(global: &[StepKey], s0: u64, s1: u64, local: &[StepKey]) -> Option<i64> {
    let g0 = (s0..s1).find(|&g| global[g as usize].frames.is_some())?;
    let l0 = local.iter().position(|k| *k == global[g0 as usize])?;
    let off = g0 as i64 - l0 as i64;
    (s0..s1)
        .all(|g| {
            let l = g as i64 - off;
            l >= 0 && local.get(l as usize) == Some(&global[g as usize])
        })
        .then_some(off)
}

/// What the planner needs of the run: how to re-wire it on a range of positions.
struct Planner<'a> {
    run: &'a RunFile,
    path: &'a Path,
    ov: &'a Overrides,
    /// Capture index of every recording position.
    index: Vec<u64>,
    full: DryRun,
}

impl Planner<'_> {
    /// Chunk `i` of the steps `s0..s1`: the first warm-up (and tail) that reproduces them.
    fn chunk(&self, i: usize, s0: u64, s1: u64, warm0: u64, tail0: u64) -> Result<ChunkDesc> {
        let m = self.index.len() as u64;
        let used: Vec<(u64, u64)> = (s0..s1)
            .filter_map(|g| self.full.steps[g as usize].frames)
            .collect();
        let pos = |i: u64| self.index.partition_point(|&x| x < i) as u64;
        let (p_lo, p_hi) = match (
            used.iter().map(|u| u.0).min(),
            used.iter().map(|u| u.1).max(),
        ) {
            (Some(lo), Some(hi)) => (pos(lo), (pos(hi) + 1).min(m)),
            _ => (0, m), // only skipped steps: read everything (rare; correct by construction)
        };
        let (mut warm, mut tail) = (warm0.max(1), tail0.max(1));
        loop {
            let start = p_lo.saturating_sub(warm);
            let end = (p_hi + tail).min(m);
            let (w, src) = wire(
                self.run.clone(),
                self.path,
                self.ov,
                Some((start as usize, end as usize)),
            )?;
            let local = dry_run(src, &w.demux)?;
            if let Some(off) = match_chunk(&self.full.steps, s0, s1, &local.steps) {
                let skipped = (s0..s1)
                    .filter(|&g| self.full.steps[g as usize].frames.is_none())
                    .count() as u64;
                return Ok(ChunkDesc {
                    index: i,
                    steps: [s0, s1],
                    frames: [start, end],
                    warmup: p_lo - start,
                    tail: end - p_hi.min(end),
                    step_offset: off,
                    local_steps: local.steps.len() as u64,
                    owned: [p_lo, p_lo], // set by the caller
                    skipped,
                });
            }
            if start == 0 && end == m {
                bail!("chunk {i}: replaying the whole recording does not reproduce steps {s0}..{s1}: the demux is not deterministic on this source");
            }
            tracing::info!(chunk = i, warm, tail, "plan: chunk needs more warm-up");
            // The warm-up first (the phase lock and the sliding window look back); the tail
            // (phase confirmation after the last frame) once the warm-up reaches the start.
            if start > 0 {
                warm = warm.saturating_mul(2);
            } else {
                tail = tail.saturating_mul(2);
            }
        }
    }
}

/// Checks that the run can be split, and returns the sink's directory and prefix.
fn check_run(w: &Wiring) -> Result<(std::path::PathBuf, String)> {
    ensure!(
        w.run.output.mode == RunModeCfg::Offline,
        "[output] mode = live drops work under load; a plan needs mode = \"offline\""
    );
    ensure!(
        matches!(w.run.source_spec(), SourceSpec::Recording { realtime: false, .. }),
        "a plan splits a recording replayed as fast as possible: [source] needs `recording` without `realtime`"
    );
    match &w.run.output.sink {
        SinkSpec::Exr { dir, name, .. } => Ok((dir.clone(), name.clone())),
        s => bail!("[output] sink = \"{s}\": chunks write one file per step, so a plan needs an EXR sequence (exr:DIR or exr-piz:DIR)"),
    }
}

/// Writes the plan of `run_path` into `out` (track.bin, then plan.json) and returns it.
///
/// # Errors
/// A run that cannot be split (live mode, a camera, a stream sink), K out of range, I/O.
pub fn make_plan(
    run_path: &Path,
    ov: &Overrides,
    opts: &PlanOptions,
    out: &Path,
) -> Result<PlanFile> {
    let bytes = std::fs::read(run_path).with_context(|| format!("{}", run_path.display()))?;
    let run = RunFile::load(run_path)?;
    let (w, source) = wire(run.clone(), run_path, ov, None)?;
    let (sink_dir, sink_name) = check_run(&w)?;
    let SourceSpec::Recording { dir, .. } = w.run.source_spec() else {
        unreachable!("checked")
    };
    let index: Vec<u64> = Recording::open(&dir)?
        .manifest()
        .frames
        .iter()
        .map(|f| f.index)
        .collect();
    let full = dry_run(source, &w.demux)?;
    let s = full.steps.len() as u64;
    let k = opts.chunks as u64;
    ensure!(
        k >= 1 && k <= s.max(1),
        "--chunks {k}: the recording makes {s} time steps; allowed 1..={}",
        s.max(1)
    );
    let track = weight_track(&w.run, &w.cb, w.dt, w.t0, w.duration)?;
    let points = track.grid(w.duration.unwrap_or(0.0));
    let tb = track_io::encode(&points);
    // A plan goes into a new folder or over an earlier plan, never into a folder of other files
    // (`--out /` or a run's output folder would get track.bin and plan.json among them).
    if let Ok(mut entries) = std::fs::read_dir(out) {
        if entries.next().is_some() && !out.join("plan.json").exists() {
            bail!(
                "--out {}: the folder exists and holds files but no plan.json; give a new folder (or an earlier plan's)",
                out.display()
            );
        }
    }
    std::fs::create_dir_all(out).with_context(|| format!("{}", out.display()))?;
    write_atomic(&out.join("track.bin"), &tb)?;
    let period = w.demux.period() as u64;
    let warm0 = opts
        .warmup
        .unwrap_or(period * (4 + u64::from(w.run.demux.max_reuse_cycles)));
    let planner = Planner {
        run: &run,
        path: run_path,
        ov,
        index,
        full,
    };
    let mut chunks = Vec::new();
    for i in 0..k {
        let (s0, s1) = (i * s / k, (i + 1) * s / k);
        chunks.push(planner.chunk(i as usize, s0, s1, warm0, 2 * period)?);
    }
    // Owned positions: from the first frame a chunk's steps use to the next chunk's.
    let m = planner.index.len() as u64;
    let mut start = 0;
    for i in 0..chunks.len() {
        let next = chunks
            .get(i + 1)
            .map_or(m, |c| (c.frames[0] + c.warmup).clamp(start, m));
        chunks[i].owned = [start, next];
        start = next;
    }
    let st = &planner.full.stats;
    let plan = PlanFile {
        format: PLAN_FORMAT,
        run: run_path.to_path_buf(),
        run_digest: digest(&bytes),
        sink: w.run.output.sink.to_string(),
        sink_dir,
        sink_name,
        recording_frames: m,
        totals: Totals {
            input_frames: planner.full.input,
            used_frames: st.used(),
            dropped_frames: st.dropped(),
            rejected_frames: st.rejected(),
            time_steps: s,
            emitted_steps: st.steps_emitted,
            skipped_steps: s - st.steps_emitted,
        },
        skipped_steps: (0..s)
            .filter(|&g| planner.full.steps[g as usize].frames.is_none())
            .collect(),
        track: TrackHeader {
            file: "track.bin".into(),
            digest: digest(&tb),
            points: points.len() as u64,
            t0: f64_hex(w.t0),
            dt: f64_hex(w.dt),
        },
        chunks,
    };
    write_atomic(&super::plan_path(out), &to_json(&plan))?;
    Ok(plan)
}
