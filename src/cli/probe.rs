//! `relume probe RUN.toml | SOURCE`: ffprobe for a capture. With a run file it opens the source
//! exactly as `relume process` would; with a bare source (a recording directory, an image
//! sequence pattern, a video file) the schedule comes from the flags or a stage program.

use crate::process::config::RunFile;
use crate::stage::program::StageProgram;
use anyhow::{Context, Result};
use std::path::{Path, PathBuf};

/// Flags of `relume probe`.
#[derive(clap::Args, Clone, Debug)]
pub struct ProbeArgs {
    /// A run file (`.toml`), or a source: a recording directory, an image-sequence pattern
    /// (`take/cam.%04d.png`, `take/cam.####.exr`, a glob) or a video file.
    #[arg(required_unless_present = "cameras")]
    pub target: Option<PathBuf>,
    /// List the GenICam cameras Aravis sees (GigE Vision discovery on every interface, USB3
    /// Vision on the bus): the id for `[source] genicam`, vendor, model, protocol, address.
    #[arg(long, conflicts_with = "target")]
    pub cameras: bool,
    /// Write the report as JSON on stdout.
    #[arg(long)]
    pub json: bool,
    /// A stage program directory (`relume stage-program`) for the stage, conditions, tracking
    /// period and rate of a bare source.
    #[arg(long, conflicts_with_all = ["stage", "conditions", "tracking_period"])]
    pub program: Option<PathBuf>,
    /// Stage of a bare source.
    #[arg(long)]
    pub stage: Option<String>,
    /// Condition set of a bare source.
    #[arg(long)]
    pub conditions: Option<String>,
    /// Tracking period of a bare source.
    #[arg(long)]
    pub tracking_period: Option<u32>,
    /// Frame rate of a bare sequence (a video's container states its own).
    #[arg(long, value_parser = crate::cli::finite_f64)]
    pub fps: Option<f64>,
    /// First frame number of a bare sequence.
    #[arg(long)]
    pub start: Option<u64>,
    /// Phase lock of a bare sequence or video (`tracking` or `signature`).
    #[arg(long, default_value = "tracking")]
    pub phase: String,
}

/// Probes the target and prints the report (text on stderr's terminal is not used: the
/// report goes to stdout, so it can be piped).
///
/// # Errors
/// A run file or program that does not load, a source that cannot be opened.
pub fn cmd_probe(a: &ProbeArgs) -> Result<()> {
    if a.cameras {
        return list_cameras(a.json);
    }
    let target = a
        .target
        .as_ref()
        .expect("clap requires it without --cameras");
    let is_run = target.extension().is_some_and(|e| e == "toml");
    let (run, path) = if is_run {
        (RunFile::load(target)?, target.clone())
    } else {
        let text = bare_run_file(a)?;
        let here = std::env::current_dir()?.join("probe.toml");
        let run = RunFile::parse(&text, &here)
            .with_context(|| format!("probing {} with:\n{text}", target.display()))?;
        (run, here)
    };
    let report = crate::process::probe::probe(run, &path)?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", report.text());
    }
    Ok(())
}

/// The run file a bare source is probed with.
fn bare_run_file(a: &ProbeArgs) -> Result<String> {
    let (mut stage, mut conditions, mut period, mut fps) = (
        a.stage
            .clone()
            .unwrap_or_else(|| super::DEFAULT_STAGE.into()),
        a.conditions
            .clone()
            .unwrap_or_else(|| super::DEFAULT_CONDITIONS.into()),
        a.tracking_period,
        a.fps,
    );
    if let Some(dir) = &a.program {
        let p = StageProgram::load(dir)?;
        stage = p.json.stage.name.clone();
        conditions = p.json.condition_set.name.clone();
        period = p.json.tracking_period;
        fps = fps.or(Some(p.json.fps));
    }
    let t = a
        .target
        .as_ref()
        .map(|p| p.display().to_string())
        .unwrap_or_default();
    let q = |s: &str| format!("{s:?}");
    let mut src = String::new();
    let recording = Path::new(&t).join("manifest.json").exists();
    let sequence = ["%", "#", "*", "?"].iter().any(|c| t.contains(c))
        || relume_ingest::decode::StillFormat::of(Path::new(&t)).is_ok();
    if recording {
        src += &format!("recording = {}\n", q(&t));
    } else {
        src += &format!(
            "{} = {}\n",
            if sequence { "sequence" } else { "video" },
            q(&t)
        );
        if let Some(f) = fps {
            src += &format!("fps = {f:?}\n");
        }
        if let Some(p) = period {
            src += &format!("tracking_period = {p}\n");
        }
        if let Some(s) = a.start.filter(|_| sequence) {
            src += &format!("start = {s}\n");
        }
    }
    let demux = if recording {
        String::new()
    } else {
        format!("[demux]\nphase = {}\n", q(&a.phase))
    };
    Ok(format!(
        "[source]\n{src}[basis]\nstage = {}\nconditions = {}\n{demux}",
        q(&stage),
        q(&conditions)
    ))
}

/// `relume probe --cameras`: one line per camera (or JSON).
#[cfg(feature = "genicam")]
fn list_cameras(json: bool) -> Result<()> {
    let cams = relume_genicam::source::list_cameras();
    if json {
        let v: Vec<serde_json::Value> = cams
            .iter()
            .map(|c| {
                serde_json::json!({"id": c.id, "vendor": c.vendor, "model": c.model,
                    "protocol": c.protocol, "address": c.address})
            })
            .collect();
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    }
    if cams.is_empty() {
        println!("no GenICam camera found (GigE Vision: is the camera on a network this machine reaches, in the same subnet? USB3 Vision: is it plugged in, and readable by this user?)");
    }
    for c in &cams {
        println!(
            "{}\t{} {}\t{}\t{}",
            c.id, c.vendor, c.model, c.protocol, c.address
        );
    }
    Ok(())
}

#[cfg(not(feature = "genicam"))]
fn list_cameras(_json: bool) -> Result<()> {
    anyhow::bail!("--cameras: this relume was built without GenICam; rebuild with `cargo build --release --features genicam` (needs Debian's libaravis-dev)")
}
