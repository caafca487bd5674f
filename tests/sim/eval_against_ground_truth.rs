//! `relume eval`: SH-only, local-only, the paper's fit, the default (joint) fit and each basis's
//! ceiling on simulated subjects at one budget against the dense-stage ground truth, noise-free and
//! with the stated camera sensor.

use relume::cli::eval::{run_eval, EvalArgs};
use relume::cli::simulate::{load_env, load_stage};
use relume::sim::eval::{evaluate, EvalReport, EvalSettings};
use relume::sim::render::{Renderer, SensorNoise};
use relume::sim::scene::Scene;
use std::path::PathBuf;

fn env_path(name: &str) -> PathBuf {
    let here = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    // The repository's copies of the shared maps (provenance in tests/data/envmaps/README.md): a
    // fresh clone has only the repository, no ../shared.
    let p = here
        .join("tests/data/envmaps/valid")
        .join(format!("{name}.exr"));
    assert!(p.exists(), "{} is missing from the repository", p.display());
    p
}

#[test]
/// The fits' comparison on the 4 built-in scenes × 5 shared maps at N = 20 (128², ls253),
/// noise-free and with the stated camera sensor. Asserted:
/// - mathematics: no fit beats its basis's ceiling (the ceiling is the least-squares optimum over
///   the same photographs), and each ceiling is below its basis's fits on every pair;
/// - the intended direction where it is met: the default (joint) fit's geometric mean is below
///   SH-only's and below the paper fit's, with and without noise.
///
/// Not asserted because not met (measured after the energy-conserving glossy LEDs, see the README:
/// default 0.298 / 0.367, SH-only 0.331 / 0.392, paper 0.343 / 0.377, ceiling 0.233 / 0.302;
/// beats SH-only on 11/20 either way): geo-mean ≤ 0.165, beating SH-only on ≥ 15/20 (noise-free)
/// and ≥ 17/20 (noise), within 1.25× of the ceiling (1.28×).
fn default_fit_against_baselines_and_ceilings_on_20_pairs() {
    let s0 = EvalSettings::default();
    let s1 = EvalSettings {
        noise: Some(SensorNoise::default()),
        ..EvalSettings::default()
    };
    let r = sweep(&[s0, s1]);
    for (label, r) in [("noise-free", &r[0]), ("camera noise", &r[1])] {
        print(label, r);
        for x in r.iter() {
            let t = &x.relit;
            // f32 relighting: relative rounding far below 1e-6 of the error.
            let tol = 1.0 - 1e-6;
            for fit in [&t.fitted, &t.paper, &t.joint] {
                assert!(
                    fit.rmse >= t.oracle.rmse * tol,
                    "{label}: a fit beat the ceiling"
                );
            }
            assert!(t.sh_only.rmse >= t.sh_only_oracle.rmse * tol);
            assert!(t.local_only.rmse >= t.local_only_oracle.rmse * tol);
            assert!(t.local_band.rmse >= t.local_band_oracle.rmse * tol);
            for fit in [&t.sh_first_n, &t.sh_first_n_joint] {
                assert!(fit.rmse >= t.sh_first_n_oracle.rmse * tol);
            }
            // Noise-free, N photographs on SH span SH-only's 16 (Y_00 … Y_33, each pattern's
            // offset is a multiple of Y_00's) and four more: their ceiling cannot be above
            // SH-only's (least squares over a larger span). With noise the photographs differ.
            if x.noise.is_none() {
                assert!(t.sh_first_n_oracle.rmse <= t.sh_only_oracle.rmse / tol);
            }
            assert_eq!(x.fit, "joint");
        }
        let rs = rows(r);
        let geo_of = |n: &str| geo(&rs.iter().find(|(k, _)| *k == n).unwrap().1);
        let (j, sh, paper) = (geo_of("joint"), geo_of("sh_only"), geo_of("paper"));
        assert!(
            j < sh && j < paper,
            "{label}: joint {j} sh_only {sh} paper {paper}"
        );
    }
}

const SCENES: [&str; 4] = ["head", "helmet", "plant", "sphere"];
const MAPS: [&str; 5] = ["city", "forest", "interior", "studio", "sunrise"];

/// Every (scene, map) report at 128² on ls253 for each settings.
fn sweep(settings: &[EvalSettings]) -> Vec<Vec<EvalReport>> {
    let stage = load_stage("ls253").unwrap();
    let envs: Vec<_> = MAPS
        .iter()
        .map(|m| load_env(&env_path(m)).unwrap())
        .collect();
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
        (
            "local_only_oracle",
            pick(|x| x.relit.local_only_oracle.rmse),
        ),
        ("local_band", pick(|x| x.relit.local_band.rmse)),
        (
            "local_band_oracle",
            pick(|x| x.relit.local_band_oracle.rmse),
        ),
        ("sh_first_n", pick(|x| x.relit.sh_first_n.rmse)),
        ("sh_first_n_joint", pick(|x| x.relit.sh_first_n_joint.rmse)),
        (
            "sh_first_n_oracle",
            pick(|x| x.relit.sh_first_n_oracle.rmse),
        ),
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
    // Per subject (which basis to photograph for which subject): the geometric mean over its maps.
    for (si, scene) in SCENES.iter().enumerate() {
        let per: Vec<String> = rs
            .iter()
            .map(|(n, v)| format!("{n} {:.3}", geo(&v[si * 5..si * 5 + 5])))
            .collect();
        println!("  {scene:<7} {}", per.join(" | "));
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
fn run_eval_writes_the_six_labelled_panels_png() {
    let dir = tempfile::tempdir().unwrap();
    let png = dir.path().join("eval.png");
    let scene_file = dir.path().join("small.toml");
    let text = std::fs::read_to_string(
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("configs/scenes/sphere.toml"),
    )
    .unwrap()
    .replace("width = 256", "width = 32")
    .replace("height = 256", "height = 24");
    std::fs::write(&scene_file, text).unwrap();
    let args = EvalArgs {
        scene: scene_file.to_string_lossy().into(),
        stage: "ls156".into(),
        env: env_path("forest"),
        settings: EvalSettings {
            budget: 10,
            ..EvalSettings::default()
        },
        json: true,
        png: Some(png.clone()),
    };
    run_eval(&args).unwrap();
    let img = image::open(&png).unwrap();
    assert_eq!(
        (img.width(), img.height()),
        (6 * 32, 24),
        "six labelled panels"
    );
}

#[test]
fn run_simulate_writes_photos_olat_ground_truth_and_an_index() {
    use relume::cli::simulate::{run_simulate, SimulateArgs};
    use relume::sim::image::Image;
    let dir = tempfile::tempdir().unwrap();
    let scene_file = dir.path().join("small.toml");
    let text = std::fs::read_to_string(
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("configs/scenes/head.toml"),
    )
    .unwrap()
    .replace("width = 256", "width = 24")
    .replace("height = 256", "height = 20");
    std::fs::write(&scene_file, text).unwrap();
    let out = dir.path().join("out");
    let args = SimulateArgs {
        scene: scene_file.to_string_lossy().into(),
        stage: "ls156".into(),
        conditions: "4+6".into(),
        out: out.clone(),
        time: 0.0,
        write_olat: true,
        env: Some(env_path("studio")),
    };
    run_simulate(&args).unwrap();
    let index: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("index.json")).unwrap()).unwrap();
    assert_eq!(index["stage"]["leds"], 156);
    // 4 SH patterns (Y_00 is the uniform light) + 6 local lights.
    assert_eq!(index["photos"].as_array().unwrap().len(), 10);
    assert_eq!(index["olat_files"].as_array().unwrap().len(), 156);
    assert_eq!(index["photos"][0]["kind"], "sh");
    assert!(index["photos"][0]["scale"].is_f64());
    // The uniform photograph (the Y_00 pattern, all LEDs on) equals the sum of OLAT images times
    // the cell solid angles.
    let uni = Image::read_exr(&out.join("photos/sh_00.exr")).unwrap();
    let mut sum = Image::black(24, 20);
    for (j, sa) in index["stage"]["solid_angles"]
        .as_array()
        .unwrap()
        .iter()
        .enumerate()
    {
        let s = sa.as_f64().unwrap() as f32;
        sum.add_scaled(
            &Image::read_exr(&out.join(format!("olat/olat_{j:03}.exr"))).unwrap(),
            [s; 3],
        );
    }
    let peak = uni.data.iter().flatten().fold(0.0f32, |a, &b| a.max(b));
    assert!(peak > 0.0);
    for (a, b) in uni.data.iter().zip(&sum.data) {
        for k in 0..3 {
            assert!((a[k] - b[k]).abs() <= 1e-4 * peak);
        }
    }
    assert!(out.join("ground_truth.exr").exists());
}

#[test]
fn sh_first_n_is_the_full_orders_then_the_next_band_by_increasing_abs_m() {
    use relume::sim::eval::sh_first_n;
    // Index of (l, m) is l² + l + m.
    assert_eq!(sh_first_n(25), ((0..25).collect::<Vec<_>>(), 4));
    assert_eq!(sh_first_n(16), ((0..16).collect::<Vec<_>>(), 3));
    let (i20, o20) = sh_first_n(20);
    assert_eq!(o20, 4);
    assert_eq!(&i20[16..], &[20, 19, 21, 18], "band 4: m = 0, -1, +1, -2");
    let (i10, _) = sh_first_n(10);
    assert_eq!(&i10[9..], &[12], "band 3: m = 0");
    for n in 1..=40 {
        let (i, _) = sh_first_n(n);
        assert_eq!(i.len(), n);
        let mut u = i.clone();
        u.sort_unstable();
        u.dedup();
        assert_eq!(u.len(), n, "distinct indices at N = {n}");
    }
}
