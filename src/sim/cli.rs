//! Entry points of the simulator's commands, taking plain data structs (the program's `main` wires
//! them to `clap`):
//! - [`run_simulate`]: `relume simulate --scene FILE --stage FILE --conditions SET --out DIR`;
//! - [`run_capture`]: a recorded time-multiplexed capture of a (moving) scene;
//! - [`run_eval`]: `relume eval --scene FILE --env FILE [--budget N] [--json]`.
//!
//! `--scene` takes a file or a built-in name (`head` — the default —, `helmet`, `plant`, `sphere`);
//! `--stage` a file or `ls156`/`ls253` (default `ls253`); `--conditions` a file or a built-in set
//! (`9+11`, `4+6`, `4+16`, `16+4`, `olat`, `sh2`, `sh4`, `uniform`).

use crate::envmap::EnvMap;
use crate::sim::capture::CaptureSpec;
use crate::sim::conditions::SetSpec;
use crate::sim::image::Image;
use crate::sim::render::{olat_mean_luminance, Renderer};
use crate::sim::scene::Scene;
use crate::sim::SimError;
use anyhow::Context;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Built-in stages, embedded: `(name, TOML)`.
pub use crate::stage::{load_stage, BUILTIN_STAGES};

/// Loads an environment map (EXR or HDR) through the core's loader, falling back to the simulator's
/// own EXR reader while the core's is interim.
///
/// # Errors
/// If neither reader can read the file.
pub fn load_env(path: &Path) -> Result<EnvMap, SimError> {
    match crate::envmap::io::load(path, &crate::envmap::io::LoadOptions::default()) {
        Ok((m, _)) => Ok(m),
        Err(core_err) => {
            let img =
                Image::read_exr(path).map_err(|e| SimError::Other(format!("{core_err}; {e}")))?;
            Ok(EnvMap::from_pixels(img.width, img.height, img.data))
        }
    }
}

/// Arguments of `relume simulate`.
#[derive(Clone, Debug)]
pub struct SimulateArgs {
    /// Scene file or built-in name.
    pub scene: String,
    /// Stage file or built-in name.
    pub stage: String,
    /// Condition-set file or built-in name.
    pub conditions: String,
    /// Output directory.
    pub out: PathBuf,
    /// Scene time (seconds) to render.
    pub time: f64,
    /// Also write every OLAT image (`olat/olat_NNN.exr`).
    pub write_olat: bool,
    /// Also write the ground truth under this EM (`ground_truth.exr`).
    pub env: Option<PathBuf>,
}

impl Default for SimulateArgs {
    fn default() -> Self {
        Self {
            scene: "head".into(),
            stage: "ls253".into(),
            conditions: "9+11".into(),
            out: PathBuf::from("sim_out"),
            time: 0.0,
            write_olat: false,
            env: None,
        }
    }
}

#[derive(Serialize)]
struct IndexStage<'a> {
    name: &'a str,
    leds: usize,
    covered_solid_angle: f64,
    directions: Vec<[f64; 3]>,
    solid_angles: &'a [f64],
}

#[derive(Serialize)]
struct IndexPhoto<'a> {
    file: String,
    #[serde(flatten)]
    condition: &'a crate::sim::conditions::Condition,
}

#[derive(Serialize)]
struct Index<'a> {
    scene: &'a str,
    scene_source: String,
    effects: Vec<&'static str>,
    time: f64,
    width: usize,
    height: usize,
    stage: IndexStage<'a>,
    conditions: &'a str,
    /// How each photograph relates to the OLAT stack.
    photo_model: &'static str,
    photos: Vec<IndexPhoto<'a>>,
    olat_files: Vec<String>,
    olat_mean_luminance: Vec<f64>,
    ground_truth: Option<String>,
    timings_ms: Timings,
}

#[derive(Serialize, Default)]
struct Timings {
    olat: f64,
    photos: f64,
    write: f64,
}

pub use crate::sim::render::{ground_truth, photographs};

/// `relume simulate`: writes `photos/<condition>.exr`, optionally `olat/olat_NNN.exr` and
/// `ground_truth.exr`, and `index.json` describing all of them.
///
/// # Errors
/// Loading inputs or writing outputs; messages name the file.
pub fn run_simulate(args: &SimulateArgs) -> anyhow::Result<()> {
    let scene = Scene::load(&args.scene)?;
    let stage = load_stage(&args.stage)?;
    let set = SetSpec::load(&args.conditions)?.build(&stage);
    let out = &args.out;
    std::fs::create_dir_all(out.join("photos"))
        .with_context(|| format!("creating {}", out.display()))?;
    let mut tm = Timings::default();
    let t = Instant::now();
    let bar = crate::progress::Progress::new(scene.camera.height as u64, "simulate", "OLAT rows");
    let olat = Renderer::new(&scene, &stage, args.time).render_olat_with(&bar);
    tm.olat = t.elapsed().as_secs_f64() * 1e3;
    let t = Instant::now();
    let photos = photographs(&scene, &stage, &set, &olat);
    tm.photos = t.elapsed().as_secs_f64() * 1e3;
    let t = Instant::now();
    let mut entries = Vec::new();
    for (c, img) in set.conditions.iter().zip(&photos) {
        let file = format!("photos/{}.exr", c.name);
        img.write_exr(&out.join(&file))?;
        entries.push(IndexPhoto { file, condition: c });
    }
    let mut olat_files = Vec::new();
    if args.write_olat {
        std::fs::create_dir_all(out.join("olat"))
            .with_context(|| format!("creating {}/olat", out.display()))?;
        bar.restart(stage.len() as u64, "OLAT files written");
        for j in 0..stage.len() {
            let file = format!("olat/olat_{j:03}.exr");
            olat.image(j).write_exr(&out.join(&file))?;
            olat_files.push(file);
            bar.inc(1);
        }
    }
    let mut gt_file = None;
    if let Some(env_path) = &args.env {
        let env = load_env(env_path)?;
        let gt = ground_truth(&stage, &olat, &env);
        gt.write_exr(&out.join("ground_truth.exr"))?;
        gt_file = Some("ground_truth.exr".to_string());
    }
    tm.write = t.elapsed().as_secs_f64() * 1e3;
    bar.finish();
    let index = Index {
        scene: &scene.name,
        scene_source: scene.source.display().to_string(),
        effects: scene.effects.names(),
        time: args.time,
        width: scene.camera.width,
        height: scene.camera.height,
        stage: IndexStage {
            name: &stage.name,
            leds: stage.len(),
            covered_solid_angle: stage.covered_solid_angle(),
            directions: stage.dirs.iter().map(|d| d.to_array()).collect(),
            solid_angles: &stage.solid_angles,
        },
        conditions: &set.name,
        photo_model:
            "photo = sum_j pattern_j * solid_angle_j * OLAT_j; OLAT_j = LED j at unit power; \
                      SH: photo(Y) = scale*photo(pattern) + offset*photo(uniform)",
        photos: entries,
        olat_files,
        olat_mean_luminance: olat_mean_luminance(&olat),
        ground_truth: gt_file,
        timings_ms: tm,
    };
    let ipath = out.join("index.json");
    std::fs::write(&ipath, serde_json::to_string_pretty(&index)?)
        .with_context(|| format!("writing {}", ipath.display()))?;
    Ok(())
}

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

/// Arguments of `relume eval`.
#[derive(Clone, Debug)]
pub struct EvalArgs {
    /// Scene file or built-in name.
    pub scene: String,
    /// Stage file or built-in name (the ground truth's LEDs).
    pub stage: String,
    /// Environment map (EXR or HDR).
    pub env: PathBuf,
    /// Budget N and method settings.
    pub settings: crate::sim::eval::EvalSettings,
    /// Print the report as JSON instead of text.
    pub json: bool,
    /// Where to write the side-by-side PNG (SH only | local only | fitted | ground truth).
    pub png: Option<PathBuf>,
}

/// `relume eval`: prints relative RMSE and PSNR of every relighting against the ground truth
/// (`relit.<row>.{rmse,psnr}` in JSON: `sh_only`, `local_only`, `paper`, `fitted` — the selected fit
/// —, `joint` and the ceilings `oracle`, `sh_only_oracle`, `local_only_oracle`) and writes the PNG
/// (labelled panels: SH only | local only | paper fit | default fit | ceiling | ground truth).
///
/// # Errors
/// Loading inputs, an impossible budget, or writing the PNG.
pub fn run_eval(args: &EvalArgs) -> anyhow::Result<()> {
    let scene = Scene::load(&args.scene)?;
    let stage = load_stage(&args.stage)?;
    let env = load_env(&args.env)?;
    let olat = Renderer::new(&scene, &stage, 0.0).render_olat();
    let (report, imgs) = crate::sim::eval::evaluate(&scene, &stage, &olat, &env, &args.settings)?;
    if let Some(png) = &args.png {
        let m = imgs.ground_truth.mean_luminance().max(1e-12) as f32;
        let panels = imgs.panels();
        let labelled: Vec<Image> = panels
            .iter()
            .map(|(l, i)| crate::sim::label::labelled(i, l, 0.25 / m))
            .collect();
        let refs: Vec<&Image> = labelled.iter().collect();
        Image::write_png_row(&refs, 0.25 / m, png)?;
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", eval_table(&report));
    }
    Ok(())
}

/// The text table of an evaluation: each basis's rows and its ceiling.
#[must_use]
pub fn eval_table(report: &crate::sim::eval::EvalReport) -> String {
    use std::fmt::Write;
    let r = &report.relit;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{} on {} ({} LEDs), budget {}{}:",
        report.scene,
        report.stage,
        report.leds,
        report.budget,
        if report.noise.is_some() {
            ", camera noise (12-bit, 10000 e- full well, 10 e- read, all-on at 80%)"
        } else {
            ", noise-free"
        }
    );
    let fitted = format!("fitted ({})", report.fit);
    for (name, sc) in [
        ("sh_only", &r.sh_only),
        ("sh_only ceiling", &r.sh_only_oracle),
        ("local_only", &r.local_only),
        ("local_only ceiling", &r.local_only_oracle),
        ("paper fit", &r.paper),
        (fitted.as_str(), &r.fitted),
        ("combination ceiling", &r.oracle),
        ("local horizon band", &r.local_band),
        ("local band ceiling", &r.local_band_oracle),
        ("sh first-N", &r.sh_first_n),
        ("sh first-N joint", &r.sh_first_n_joint),
        ("sh first-N ceiling", &r.sh_first_n_oracle),
    ] {
        let _ = writeln!(
            s,
            "  {name:<20} rmse {:.4}  psnr {:6.2} dB",
            sc.rmse, sc.psnr
        );
    }
    s
}
