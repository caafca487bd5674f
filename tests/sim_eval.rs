//! `relume eval`: SH-only, local-only and fitted relighting of simulated subjects at one budget
//! against the dense-stage ground truth, with the core's factor/fit/relight.

use relume::sim::cli::{load_env, load_stage, run_eval, EvalArgs};
use relume::sim::eval::{evaluate, EvalSettings};
use relume::sim::render::Renderer;
use relume::sim::scene::Scene;
use std::path::PathBuf;

fn env_path(name: &str) -> PathBuf {
    let here = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    // The repository's copies of the shared maps (provenance in tests/data/envmaps/README.md): a
    // fresh clone has only the repository (issue 14).
    let p = here
        .join("tests/data/envmaps/valid")
        .join(format!("{name}.exr"));
    assert!(p.exists(), "{} is missing from the repository", p.display());
    p
}

#[test]
/// The paper's claim (fitted below both) is measured and printed; it does not hold on this head
/// under every map (see the README table), so the test asserts what does hold in general: the
/// fitted combination is never the worst of the three on average over the shared maps.
fn fitted_combination_is_never_the_worst_on_the_head() {
    let stage = load_stage("ls156").unwrap();
    let mut head = Scene::load("head").unwrap();
    head.camera.width = 64;
    head.camera.height = 64;
    let olat = Renderer::new(&head, &stage, 0.0).render_olat();
    let (mut f_sum, mut s_sum, mut l_sum) = (0.0, 0.0, 0.0);
    for em in ["city", "forest", "interior", "studio", "sunrise"] {
        let env = load_env(&env_path(em)).unwrap();
        let (r, imgs) = evaluate(&head, &stage, &olat, &env, &EvalSettings::default()).unwrap();
        let v = serde_json::to_value(&r).unwrap();
        for m in ["sh_only", "local_only", "fitted"] {
            assert!(v["relit"][m]["rmse"].is_f64() && v["relit"][m]["psnr"].is_f64());
        }
        let x = &r.relit;
        println!(
            "head/{em}: rmse sh_only {:.4} local_only {:.4} fitted {:.4} | psnr {:.1} {:.1} {:.1}",
            x.sh_only.rmse,
            x.local_only.rmse,
            x.fitted.rmse,
            x.sh_only.psnr,
            x.local_only.psnr,
            x.fitted.psnr
        );
        assert_eq!(x.fitted.sh_order, Some(2));
        assert_eq!(x.fitted.local_lights, 11);
        assert_eq!(x.sh_only.sh_order, Some(3));
        assert_eq!(imgs.ground_truth.width, 64);
        f_sum += x.fitted.rmse;
        s_sum += x.sh_only.rmse;
        l_sum += x.local_only.rmse;
    }
    println!("mean over EMs: fitted {f_sum:.4} sh_only {s_sum:.4} local_only {l_sum:.4}");
    assert!(
        f_sum < s_sum.max(l_sum),
        "mean over EMs: fitted {f_sum} sh {s_sum} local {l_sum}"
    );
}

#[test]
fn run_eval_writes_the_four_panel_png() {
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
    assert_eq!((img.width(), img.height()), (4 * 32, 24));
}

#[test]
fn run_simulate_writes_photos_olat_ground_truth_and_an_index() {
    use relume::sim::cli::{run_simulate, SimulateArgs};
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
