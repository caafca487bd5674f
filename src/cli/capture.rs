//! `relume capture`: a recorded time-multiplexed capture of a (moving) simulated subject, written
//! in the runtime's recording format. With `--program DIR` the stage, the conditions (their
//! drive levels), the tracking period, the rate and the sequence come from a stage program
//! (`relume stage-program`), the file a real stage's sequencer reads.

use super::simulate::load_env;
use super::{DEFAULT_CONDITIONS, DEFAULT_STAGE};
use crate::sim::capture::{CaptureSpec, DEFAULT_CAPTURE_FPS};
use crate::sim::conditions::SetSpec;
use crate::sim::scene::Scene;
use crate::stage::load_stage;
use crate::stage::program::{StageProgram, PROGRAM_FILE};
use relume_pipeline::Label;
use std::path::{Path, PathBuf};

/// Arguments of a recorded capture.
#[derive(Clone, Debug)]
pub struct CaptureArgs {
    /// Scene file or built-in name.
    pub scene: String,
    /// Stage file or built-in name (default [`DEFAULT_STAGE`], or the program's).
    pub stage: Option<String>,
    /// Condition-set file or built-in name (default [`DEFAULT_CONDITIONS`], or the program's).
    pub conditions: Option<String>,
    /// Camera frame rate (default [`DEFAULT_CAPTURE_FPS`], or the program's); replaces
    /// `spec.fps`.
    pub fps: Option<f64>,
    /// A stage program directory to take the stage, conditions, rate and schedule from.
    pub program: Option<PathBuf>,
    /// Output recording directory (must not hold a recording).
    pub out: PathBuf,
    /// Frames, tracking period, drops, forms, a frozen subject (its rate is replaced).
    pub spec: CaptureSpec,
    /// Replace the scene's motion by a constant turn about +Y, degrees per second.
    pub yaw_speed: Option<f64>,
    /// `WIDTHxHEIGHT` replacing the scene camera's image size.
    pub size: Option<String>,
    /// Scene times of ground-truth relit frames (written to `OUT/truth/`).
    pub truth_at: Vec<f64>,
    /// The EM of the ground-truth frames.
    pub truth_env: Option<PathBuf>,
}

/// The fastest head turn a capture may simulate, degrees per second (100 turns a second).
pub const MAX_YAW_SPEED: f64 = 36_000.0;

/// The largest image side `--size` accepts.
pub const MAX_CAPTURE_SIDE: usize = 8192;

/// Parses `--size WIDTHxHEIGHT` (each side 1..=[`MAX_CAPTURE_SIDE`]).
///
/// # Errors
/// Not of the form `WxH`, or a side out of range.
pub fn parse_size(s: &str) -> anyhow::Result<(usize, usize)> {
    let bad = || {
        anyhow::anyhow!(
            "--size {s:?}: expected WIDTHxHEIGHT, each side 1..={MAX_CAPTURE_SIDE} (e.g. 128x128)"
        )
    };
    let (w, h) = s.split_once(['x', 'X']).ok_or_else(bad)?;
    let w: usize = w.trim().parse().map_err(|_| bad())?;
    let h: usize = h.trim().parse().map_err(|_| bad())?;
    if !(1..=MAX_CAPTURE_SIDE).contains(&w) || !(1..=MAX_CAPTURE_SIDE).contains(&h) {
        return Err(bad());
    }
    Ok((w, h))
}

/// Writes a recorded time-multiplexed capture through the pipeline's `RecordingWriter`.
///
/// # Errors
/// Loading inputs or writing the recording.
pub fn run_capture(args: &CaptureArgs) -> anyhow::Result<()> {
    let mut scene = Scene::load(&args.scene)?;
    if let Some(w) = args.yaw_speed {
        if !(w.is_finite() && w.abs() <= MAX_YAW_SPEED) {
            anyhow::bail!("--yaw-speed {w}: allowed range is -{MAX_YAW_SPEED}..={MAX_YAW_SPEED} degrees per second");
        }
        scene = scene.with_yaw_speed(w);
    }
    if let Some(sz) = &args.size {
        let (w, h) = parse_size(sz)?;
        scene.camera.width = w;
        scene.camera.height = h;
    }
    let env = match (&args.truth_env, args.truth_at.is_empty()) {
        (Some(p), _) => Some(load_env(p)?),
        (None, false) => {
            anyhow::bail!("--truth-at needs --truth-env FILE (the EM of the ground-truth frames)")
        }
        (None, true) => None,
    };
    if let Some(t) = args.truth_at.iter().find(|t| !t.is_finite()) {
        anyhow::bail!("--truth-at {t}: must be finite");
    }
    let mut spec = args.spec.clone();
    let (stage, set, sequence) = match &args.program {
        Some(dir) => {
            let (p, labels) = load_program(args, dir)?;
            spec.fps = p.json.fps;
            spec.tracking_period = p.json.tracking_period;
            (p.stage(), p.condition_set(), Some(labels))
        }
        None => {
            let stage = load_stage(args.stage.as_deref().unwrap_or(DEFAULT_STAGE))?;
            let set = SetSpec::load(args.conditions.as_deref().unwrap_or(DEFAULT_CONDITIONS))?
                .build(&stage);
            spec.fps = args.fps.unwrap_or(DEFAULT_CAPTURE_FPS);
            (stage, set, None)
        }
    };
    let bar = crate::progress::Progress::new(spec.frames, "capture", "frames written");
    let s = crate::sim::capture::write_capture_sequenced(
        &scene,
        &stage,
        &set,
        &spec,
        sequence.as_deref(),
        &args.out,
        &bar,
    )?;
    if let Some(env) = &env {
        let tdir = args.out.join("truth");
        crate::sim::capture::write_truth(&scene, &stage, env, &args.truth_at, &tdir)?;
        tracing::info!(frames = args.truth_at.len(), dir = %tdir.display(), "ground truth written");
    }
    tracing::info!(
        frames = s.frames,
        rendered = s.rendered_frames,
        from_olat = s.from_olat,
        "capture written"
    );
    Ok(())
}

/// The program in `dir` and its sequence as frame labels, each flag given beside `--program`
/// checked against it.
///
/// # Errors
/// Loading the program, a sequence other than relume's schedule, a flag that disagrees.
fn load_program(args: &CaptureArgs, dir: &Path) -> anyhow::Result<(StageProgram, Vec<Label>)> {
    let p = StageProgram::load(dir)?;
    let labels = super::stage_program::program_labels(&p, dir)?;
    let (stage, set) = (p.stage(), p.condition_set());
    let file = dir.join(PROGRAM_FILE);
    let disagree = |flag: String, has: String| {
        anyhow::anyhow!(
            "{flag} disagrees with the program {}, which has {has}; leave the flag out or write the program again",
            file.display()
        )
    };
    if let Some(s) = &args.stage {
        let given = load_stage(s)?;
        if given.name != stage.name || given.dirs != stage.dirs {
            return Err(disagree(
                format!("--stage {s} (stage {}, {} LEDs)", given.name, given.len()),
                format!("stage {}, {} LEDs", stage.name, stage.len()),
            ));
        }
    }
    if let Some(c) = &args.conditions {
        let given = SetSpec::load(c)?.build(&stage);
        if given.name != set.name || given.conditions != set.conditions {
            return Err(disagree(
                format!(
                    "--conditions {c} (set {}, {} conditions)",
                    given.name,
                    given.conditions.len()
                ),
                format!("set {}, {} conditions", set.name, set.conditions.len()),
            ));
        }
    }
    if let Some(f) = args.fps.filter(|&f| f != p.json.fps) {
        return Err(disagree(
            format!("--fps {f}"),
            format!("fps {}", p.json.fps),
        ));
    }
    if let Some(t) = args
        .spec
        .tracking_period
        .filter(|&t| Some(t) != p.json.tracking_period)
    {
        let has = p
            .json
            .tracking_period
            .map_or("no tracking period".into(), |t| {
                format!("tracking period {t}")
            });
        return Err(disagree(format!("--tracking-period {t}"), has));
    }
    Ok((p, labels))
}
