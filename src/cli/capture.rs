//! `relume capture`: a recorded time-multiplexed capture of a (moving) simulated subject, written
//! in the runtime's recording format.

use super::simulate::load_env;
use crate::sim::capture::CaptureSpec;
use crate::sim::conditions::SetSpec;
use crate::sim::scene::Scene;
use crate::stage::load_stage;
use std::path::PathBuf;

/// Arguments of a recorded capture.
#[derive(Clone, Debug)]
pub struct CaptureArgs {
    /// Scene file or built-in name.
    pub scene: String,
    /// Stage file or built-in name.
    pub stage: String,
    /// Condition-set file or built-in name.
    pub conditions: String,
    /// Output recording directory (must not hold a recording).
    pub out: PathBuf,
    /// Frames, rate, tracking period, drops, forms, a frozen subject.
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
    let stage = load_stage(&args.stage)?;
    let set = SetSpec::load(&args.conditions)?.build(&stage);
    let bar = crate::progress::Progress::new(args.spec.frames, "capture", "frames written");
    let s =
        crate::sim::capture::write_capture_with(&scene, &stage, &set, &args.spec, &args.out, &bar)?;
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
