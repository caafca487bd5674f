//! `relume simulate`: a subject on a light stage, photographed under every condition (and the
//! OLAT stack and ground truth on request).
//!
//! `--scene` takes a file or a built-in name (`head` — the default —, `helmet`, `plant`, `sphere`);
//! `--stage` a file or `ls156`/`ls253` (default `ls253`); `--conditions` a file or a built-in set
//! (`9+11`, `4+6`, `4+16`, `16+4`, `olat`, `sh2`, `sh4`, `uniform`).

use crate::envmap::EnvMap;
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
