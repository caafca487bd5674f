//! The report's cluster cost model: frames per node-hour of a chunked run
//! (`relume plan` + `relume process --plan --chunk`) against one `relume process` run on the same
//! machine, at 256² and 1080p, and what an hour of capture at 1000 fps costs in node-hours.

use super::{median, num, Ctx, Section, Table};
use crate::process::chunk::{make_plan, run_chunk, PlanOptions};
use crate::process::{build_and_run, Overrides, RunFile};
use relume_pipeline::recording::{schedule_label, write_synthetic, RecordingMeta};
use relume_pipeline::run::StopFlag;
use std::path::Path;
use std::time::Instant;

/// Frames of one hour at 1000 fps.
const HOUR_AT_1000: f64 = 3.6e6;

/// A labelled recording of `frames` synthetic f16 frames (9+11 on ls253, a tracking frame every 21).
fn record(dir: &Path, w: usize, h: usize, frames: u64, names: Vec<String>) -> anyhow::Result<()> {
    let meta = RecordingMeta {
        width: w as u32,
        height: h as u32,
        fps: 1000.0,
        conditions: names,
        tracking_period: Some(21),
        write_exr: false,
        write_fast: true,
    };
    write_synthetic(
        dir,
        meta,
        frames,
        |k| schedule_label(k % 21, 20, Some(21)),
        |k, i| ((i as u64 * 7 + k * 13) % 1000) as f32 / 1000.0,
    )?;
    Ok(())
}

/// What [`measure`] found at one size.
#[derive(Clone, Copy, Debug)]
pub struct ClusterCost {
    /// Output fps of one `relume process` run (the baseline).
    pub single_fps: f64,
    /// The sequence's output frames over the summed time of the chunk runs.
    pub chunked_fps: f64,
    /// Wall time of `relume plan`, and the weight track's grid points.
    pub plan_s: f64,
    pub track_points: u64,
    /// Frames the chunks read (warm-up and tail included).
    pub frames_read: u64,
}

/// Records `frames` synthetic frames of `w`×`h` into `dir`, then times one run and a 2-chunk plan.
///
/// # Errors
/// Writing the recording, a run failing.
pub fn measure(dir: &Path, w: usize, h: usize, frames: u64) -> anyhow::Result<ClusterCost> {
    let stage = crate::stage::load_stage("ls253")?;
    let set = crate::stage::SetSpec::load("9+11")?.build(&stage);
    let names = set.conditions.iter().map(|c| c.name.clone()).collect();
    let rec = dir.join(format!("rec-{w}x{h}"));
    record(&rec, w, h, frames, names)?;
    let rf = dir.join(format!("run-{w}x{h}.toml"));
    std::fs::write(&rf, format!("[source]\nrecording = {rec:?}\nform = \"fast\"\n[basis]\nstage = \"ls253\"\nconditions = \"9+11\"\n[demux]\nmode = \"sliding\"\n[env]\nspin_deg_per_s = 30.0\n[fit]\ntemporal = \"causal\"\n[output]\nsink = \"exr:{}\"\nworkers = 2\nqueue = 8\n", dir.join(format!("single-{w}x{h}")).display()))?;
    let t = Instant::now();
    let o = build_and_run(
        RunFile::load(&rf)?,
        &rf,
        &Overrides::default(),
        StopFlag::new(),
    )?;
    let single = o.summary.output_frames as f64 / t.elapsed().as_secs_f64();
    let ov = Overrides {
        sink: Some(format!("exr:{}", dir.join(format!("chunked-{w}x{h}")).display()).parse()?),
        ..Default::default()
    };
    let plan_dir = dir.join(format!("plan-{w}x{h}"));
    let t = Instant::now();
    let plan = make_plan(
        &rf,
        &ov,
        &PlanOptions {
            chunks: 2,
            warmup: None,
        },
        &plan_dir,
    )?;
    let plan_s = t.elapsed().as_secs_f64();
    let t = Instant::now();
    for i in 0..plan.chunks.len() {
        run_chunk(&rf, &plan_dir, i, &ov, StopFlag::new())?;
    }
    let chunked = plan.totals.emitted_steps as f64 / t.elapsed().as_secs_f64();
    let frames_read = plan.chunks.iter().map(|c| c.frames[1] - c.frames[0]).sum();
    Ok(ClusterCost {
        single_fps: single,
        chunked_fps: chunked,
        plan_s,
        track_points: plan.track.points,
        frames_read,
    })
}

/// The cost-model section.
///
/// # Errors
/// Writing the temporary recordings, a run failing.
pub fn cluster_cost(ctx: &Ctx) -> anyhow::Result<Section> {
    let mut sec = Section::new(
        "8. Cost on a cluster",
        "One node = this machine. A synthetic labelled 1000-fps recording (9+11 on ls253, tracking frame every 21, sliding demux, causal fit, EXR sink, 2 workers) is relit once by `relume process` (the baseline) and once as a 2-chunk plan (`relume plan`, then each chunk in turn). Chunked fps counts the sequence's frames over the summed chunk time (warm-up and tail frames are read twice). Node-hours for one hour at 1000 fps = 3.6 M frames / (chunked fps · 3600); the plan itself (one demux pass and the weight track, on one machine) is extrapolated per track point (sliding: 3.6 M points; block: 171 k).",
    );
    let sizes: &[(usize, usize, u64)] = if ctx.quick {
        &[(32, 32, 84), (64, 64, 84)]
    } else {
        &[(256, 256, 420), (1920, 1080, 63)]
    };
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos());
    let dir = std::env::temp_dir().join(format!("relume-cluster-{}-{nanos}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let reps = if ctx.quick { 1 } else { 3 };
    let mut t = Table::new(
        &format!(
            "Frames per node-hour: one run against a chunked run. {}",
            ctx.machine.line(reps)
        ),
        &[
            "size",
            "frames",
            "single fps",
            "chunked fps",
            "chunked frames / node-hour",
            "node-hours, 1 h at 1000 fps",
            "plan ms / track point",
            "plan hours, 1 h at 1000 fps (sliding / block)",
        ],
    );
    for &(w, h, frames) in sizes {
        let mut runs = Vec::new();
        for _ in 0..reps {
            let r = measure(&dir, w, h, frames);
            let _ = std::fs::remove_dir_all(&dir);
            std::fs::create_dir_all(&dir)?;
            runs.push(r?);
        }
        let med =
            |f: &dyn Fn(&ClusterCost) -> f64| median(&mut runs.iter().map(f).collect::<Vec<_>>());
        let (single, chunked) = (med(&|c| c.single_fps), med(&|c| c.chunked_fps));
        let per_point = med(&|c| c.plan_s / c.track_points as f64);
        let read = runs[0].frames_read;
        t.push(vec![
            format!("{w}×{h}"),
            format!("{frames} ({read} read)"),
            num(single),
            num(chunked),
            num(chunked * 3600.0),
            num(HOUR_AT_1000 / (chunked * 3600.0)),
            num(per_point * 1e3),
            format!(
                "{} / {}",
                num(per_point * HOUR_AT_1000 / 3600.0),
                num(per_point * HOUR_AT_1000 / 21.0 / 3600.0)
            ),
        ]);
    }
    let _ = std::fs::remove_dir_all(&dir);
    sec.tables.push(t);
    if ctx.quick {
        sec.notes.push(
            "Quick report: 32² and 64² only; the full report measures 256² and 1080p.".into(),
        );
    }
    Ok(sec)
}
