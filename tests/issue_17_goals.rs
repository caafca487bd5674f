//! Issue 17: the default fit against SH-only, local-only, the paper's fit and each basis's ceiling
//! on the 4 built-in scenes × 5 shared maps at N = 20 (128², 253-LED ground truth), noise-free and
//! with the stated camera sensor.

use relume::sim::cli::{load_env, load_stage};
use relume::sim::eval::{evaluate, EvalReport, EvalSettings};
use relume::sim::render::{Renderer, SensorNoise};
use relume::sim::scene::Scene;
use std::path::PathBuf;

const SCENES: [&str; 4] = ["head", "helmet", "plant", "sphere"];
const MAPS: [&str; 5] = ["city", "forest", "interior", "studio", "sunrise"];

fn env_path(name: &str) -> PathBuf {
    // The repository's copies of the shared maps (provenance in tests/data/envmaps/README.md).
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/envmaps/valid")
        .join(format!("{name}.exr"))
}

/// Every (scene, map) report at 128² on ls253 for each settings.
fn sweep(settings: &[EvalSettings]) -> Vec<Vec<EvalReport>> {
    let stage = load_stage("ls253").unwrap();
    let envs: Vec<_> = MAPS.iter().map(|m| load_env(&env_path(m)).unwrap()).collect();
    let mut out = vec![Vec::new(); settings.len()];
    for name in SCENES {
        let mut scene = Scene::load(name).unwrap();
        scene.camera.width = 128;
        scene.camera.height = 128;
        let olat = Renderer::new(&scene, &stage, 0.0).render_olat();
        for env in &envs {
            for (o, s) in out.iter_mut().zip(settings) {
                o.push(evaluate(&scene, &stage, &olat, env, s).unwrap().0);
            }
        }
    }
    out
}

fn geo(v: &[f64]) -> f64 {
    (v.iter().map(|x| x.ln()).sum::<f64>() / v.len() as f64).exp()
}

fn rows(r: &[EvalReport]) -> Vec<(&'static str, Vec<f64>)> {
    let pick = |f: fn(&EvalReport) -> f64| r.iter().map(f).collect::<Vec<f64>>();
    vec![
        ("sh_only", pick(|x| x.relit.sh_only.rmse)),
        ("local_only", pick(|x| x.relit.local_only.rmse)),
        ("paper", pick(|x| x.relit.paper.rmse)),
        ("joint", pick(|x| x.relit.joint.rmse)),
        ("oracle", pick(|x| x.relit.oracle.rmse)),
        ("sh_only_oracle", pick(|x| x.relit.sh_only_oracle.rmse)),
        ("local_only_oracle", pick(|x| x.relit.local_only_oracle.rmse)),
    ]
}

fn print(label: &str, r: &[EvalReport]) {
    let rs = rows(r);
    let sh = rs[0].1.clone();
    println!("== {label}");
    for (n, v) in &rs {
        let beats = v.iter().zip(&sh).filter(|(a, b)| a < b).count();
        println!("  {n:<18} geo {:.4}  beats sh_only {beats}/20", geo(v));
    }
    for (i, x) in r.iter().enumerate() {
        println!(
            "  {:<7} {:<9} sh {:.4} local {:.4} paper {:.4} joint {:.4} oracle {:.4}",
            SCENES[i / 5],
            MAPS[i % 5],
            x.relit.sh_only.rmse,
            x.relit.local_only.rmse,
            x.relit.paper.rmse,
            x.relit.joint.rmse,
            x.relit.oracle.rmse
        );
    }
}

#[test]
#[ignore = "prints the whole sweep (minutes in release); run with --ignored --nocapture"]
fn print_sweep() {
    use relume::fit_joint::Estimate;
    let mut settings = Vec::new();
    for noise in [None, Some(SensorNoise::default())] {
        for estimate in [Estimate::ModelOnly] {
            settings.push(EvalSettings {
                noise,
                estimate,
                ..EvalSettings::default()
            });
        }
    }
    let r = sweep(&settings);
    for (s, r) in settings.iter().zip(&r) {
        print(&format!("noise {} estimate {:?}", s.noise.is_some(), s.estimate), r);
    }
}

#[test]
#[ignore = "diagnostic print"]
fn print_calibration() {
    use relume::sim::eval::{bases, Captured};
    let stage = load_stage("ls253").unwrap();
    let env = load_env(&env_path("sunrise")).unwrap();
    for name in SCENES {
        let mut scene = Scene::load(name).unwrap();
        scene.camera.width = 64;
        scene.camera.height = 64;
        let olat = Renderer::new(&scene, &stage, 0.0).render_olat();
        let b = bases(&EvalSettings::default()).unwrap();
        let c = Captured::new(&scene, &stage, &olat, (64, 32), (b[2].0, &b[2].1), None);
        let g = c.photo_gram();
        let f = c.stage_fit(&stage, &g, Default::default());
        let nz: Vec<usize> = f.weights.iter().map(|w| w.iter().filter(|x| **x > 0.0).count()).collect();
        println!("{name}: misfit {:?} atoms used {nz:?}", f.misfit);
        let _ = &env;
    }
}
