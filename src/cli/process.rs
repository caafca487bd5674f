//! `relume process`: a run file and its command-line overrides; runs it (under the control
//! server with `--control`, one chunk of a plan with `--plan --chunk`), prints the summary and
//! checks the accounting.

use crate::process::config::RunModeCfg;
use anyhow::{bail, Context, Result};
use relume_pipeline::sink::SinkSpec;
use std::path::PathBuf;

/// `relume process`: a run file and its command-line overrides.
#[derive(clap::Args)]
pub struct ProcessArgs {
    /// The run file (configs/runs/*.toml).
    run: PathBuf,
    /// Override [output].sink: exr:DIR, exr-piz:DIR, png:DIR, y4m:FILE|-, y4m420:FILE|-, v4l2:DEV
    #[arg(long)]
    sink: Option<relume_pipeline::sink::SinkSpec>,
    /// Pace the replay at the capture rate.
    #[arg(long)]
    realtime: bool,
    /// Override [output].mode.
    #[arg(long, value_enum)]
    mode: Option<crate::process::RunModeCfg>,
    /// Override [fit].lambda.
    #[arg(value_parser = crate::cli::finite_f64, long)]
    lambda: Option<f64>,
    /// Override [fit].temporal.
    #[arg(long, value_enum)]
    temporal: Option<crate::process::Temporal>,
    /// Print the run summary as JSON on stdout (not with a y4m:- sink).
    #[arg(long)]
    json: bool,
    /// Serve live control (status, edits, EM rotation, pause) and a web page on ADDR
    /// (IP:PORT or a port on 127.0.0.1); a token printed at start guards changes.
    #[arg(long)]
    control: Option<String>,
    /// A lighting edit, e.g. `light=L3:scale=0.5`, `light=dir:0,1,0:widen=0.4`, `sh:scale=1.2`
    /// (repeatable; see README "Lighting edits").
    #[arg(long = "edit")]
    edits: Vec<String>,
    /// Run one chunk of a plan made by `relume plan` (with --chunk).
    #[arg(long, requires = "chunk")]
    plan: Option<PathBuf>,
    /// The chunk of --plan to run (0..K-1; with Slurm: $SLURM_ARRAY_TASK_ID).
    #[arg(long, requires = "plan")]
    chunk: Option<usize>,
    /// Skip the steps an earlier, interrupted run already wrote (EXR sequences; `[output] resume`).
    #[arg(long)]
    resume: bool,
}

impl ProcessArgs {
    fn overrides(&self) -> crate::process::Overrides {
        crate::process::Overrides {
            sink: self.sink.clone(),
            realtime: self.realtime,
            mode: self.mode,
            lambda: self.lambda,
            temporal: self.temporal,
            edits: self.edits.clone(),
            resume: self.resume,
            controls: None,
        }
    }
}

/// `relume process`: with `--control`, under the control server; else build, run, print the
/// summary, then check the accounting and that frames were written.
pub fn cmd_process(p: &ProcessArgs) -> Result<()> {
    if let Some(addr) = &p.control {
        return crate::control::run_with_control(&p.run, p.overrides(), addr);
    }
    let stop = relume_pipeline::run::StopFlag::new();
    stop.install_signal_handlers()
        .context("installing SIGINT/SIGTERM handlers")?;
    if let (Some(plan), Some(i)) = (&p.plan, p.chunk) {
        let r = crate::process::chunk::run_chunk(&p.run, plan, i, &p.overrides(), stop)?;
        eprintln!("chunk {i}: {:?}", r.steps);
        return Ok(());
    }
    let file = crate::process::RunFile::load(&p.run)?;
    let offline = p.mode.unwrap_or(file.output.mode) == RunModeCfg::Offline;
    let sink = p.sink.clone().unwrap_or_else(|| file.output.sink.clone());
    // A progress bar on a terminal for offline runs, fed by the run's live metrics.
    let mut ov = p.overrides();
    let progress = (file.output.mode == crate::process::config::RunModeCfg::Offline)
        .then(|| {
            let controls = ov.controls.get_or_insert_with(Default::default).clone();
            let total = crate::process::progress::total_frames(&file);
            crate::process::progress::RunProgress::start(controls.metrics.clone(), total)
        })
        .flatten();
    let out = crate::process::build_and_run(file, &p.run, &ov, stop.clone());
    drop(progress);
    let out = out?;
    // The summary first, so the numbers the checks below use are on screen.
    if p.json {
        println!("{}", serde_json::to_string(&out.summary)?);
    } else {
        eprintln!("{}", out.summary);
    }
    if let Some(m) = &out.motion {
        let pct = |n: u64, of: u64| {
            if of == 0 {
                0.0
            } else {
                100.0 * n as f64 / of as f64
            }
        };
        eprintln!(
            "motion compensation: {} steps along the flow ({} flows, {} photographs warped to a reference), {} unwarped for want of two tracking frames; unreliable flow {:.2}% of pixels (used unwarped), {:.2}% of samples outside the image (used unwarped)",
            m.steps,
            m.flows,
            m.aligned_photos,
            m.steps_without_flow,
            pct(m.counts.unreliable, m.counts.pixels),
            pct(m.counts.border, m.counts.border + m.counts.warped)
        );
    }
    if let Some(i) = &out.ingest {
        eprintln!("capture: {i}");
    }
    out.summary.check_accounting().context("run accounting")?;
    // An offline run stopped by a signal did not finish its job: say so in the exit status, with
    // what was written and how to go on. (A live run ended by the operator is a normal end.)
    if let (true, true, Some(signal)) = (out.summary.stopped_early, offline, stop.signal()) {
        return Err(Interrupted {
            signal,
            written: out.summary.output_frames + out.summary.step_skips.resumed,
            steps: out.summary.time_steps,
            resume: resume_command(&sink),
        }
        .into());
    }
    if let Some(why) = out.why_no_output() {
        bail!("{}: no frame written: {why}", p.run.display());
    }
    Ok(())
}

/// An offline run stopped by SIGINT or SIGTERM: the process exits with `128 + signal` (130, 143),
/// after the run finished or discarded its in-flight steps (the sinks write each file under a
/// temporary name and rename it, so no partial file is left).
#[derive(Debug, thiserror::Error)]
#[error(
    "interrupted by {} after {written} of {steps} steps were written; {resume}",
    signal_name(*signal)
)]
pub struct Interrupted {
    /// The signal number.
    pub signal: i32,
    /// Steps on disk (this run's and a resumed run's).
    pub written: u64,
    /// Steps the run had assembled when it stopped.
    pub steps: u64,
    /// What to run to go on.
    pub resume: String,
}

fn signal_name(signal: i32) -> String {
    match signal {
        2 => "SIGINT".into(),
        15 => "SIGTERM".into(),
        s => format!("signal {s}"),
    }
}

/// The command that goes on from where an interrupted run stopped: this command line with
/// `--resume` for an EXR sequence (which skips the frames on disk), else the same command (the
/// other sinks start again).
fn resume_command(sink: &SinkSpec) -> String {
    let mut args: Vec<String> = std::env::args().collect();
    let can_resume = matches!(sink, SinkSpec::Exr { .. });
    if can_resume && !args.iter().any(|a| a == "--resume") {
        args.push("--resume".into());
    }
    let line = args
        .iter()
        .map(|a| shell_quote(a))
        .collect::<Vec<_>>()
        .join(" ");
    if can_resume {
        format!("resume with: {line}")
    } else {
        format!("the sink {sink} cannot resume; start again with: {line}")
    }
}

/// `s` quoted for a POSIX shell when it holds anything but plain path characters.
fn shell_quote(s: &str) -> String {
    let plain = !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || "-_./:=+,%@".contains(c));
    if plain {
        s.to_string()
    } else {
        format!("'{}'", s.replace('\'', "'\\''"))
    }
}
