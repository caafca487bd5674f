//! `relume plan`: split a recorded run into chunks for a cluster, or verify a plan's merged
//! output.

use anyhow::{bail, Result};
use std::path::PathBuf;

/// `relume plan`: make a plan of chunks, or verify one.
#[derive(clap::Args)]
pub struct PlanArgs {
    /// The run file (not with --verify).
    #[arg(required_unless_present = "verify", conflicts_with = "verify")]
    run: Option<PathBuf>,
    /// Number of chunks K.
    #[arg(long, requires = "run")]
    chunks: Option<usize>,
    /// The plan directory to write.
    #[arg(long, requires = "run")]
    out: Option<PathBuf>,
    /// Frames of demuxer warm-up to try first (default: a few schedule periods).
    #[arg(long)]
    warmup: Option<u64>,
    /// Check a plan's chunks: every step once, the summed accounting; print reruns.
    #[arg(long, value_name = "PLAN")]
    verify: Option<PathBuf>,
}

/// `relume plan`: make a plan, or verify one (non-zero exit when anything is missing).
pub fn cmd_plan(a: PlanArgs) -> Result<()> {
    use crate::process::chunk;
    let PlanArgs {
        run,
        chunks,
        out,
        warmup,
        verify,
    } = a;
    if let Some(dir) = verify {
        let v = chunk::verify_plan(&dir)?;
        print!("{}", v.report(&dir));
        if !v.ok() {
            bail!("{}: plan not complete", dir.display());
        }
        return Ok(());
    }
    let (Some(run), Some(k), Some(out)) = (run, chunks, out) else {
        bail!("relume plan RUN.toml --chunks K --out PLAN/  (or: relume plan --verify PLAN/)");
    };
    let opts = chunk::PlanOptions { chunks: k, warmup };
    let plan = chunk::make_plan(&run, &crate::process::Overrides::default(), &opts, &out)?;
    let t = &plan.totals;
    eprintln!(
        "{}: {} chunks over {} steps ({} frames, {} track points)",
        out.display(),
        plan.chunks.len(),
        t.time_steps,
        t.input_frames,
        plan.track.points
    );
    for c in &plan.chunks {
        eprintln!(
            "  chunk {}: steps {}..{}, frames {}..{} (warm-up {}, tail {})",
            c.index, c.steps[0], c.steps[1], c.frames[0], c.frames[1], c.warmup, c.tail
        );
    }
    Ok(())
}
