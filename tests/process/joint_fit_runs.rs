//! The joint fit in the main job: `relume process` with `[fit] method = "joint"` (the joint fit,
//! calibrated on the capture's own photographs) against `method = "paper"` (the paper's 12
//! weights), both against the simulator's ground truth of the same subject under the same EM.

use relume::sim::capture::{write_capture, write_truth, CaptureSpec};
use relume::sim::image::{relative_rmse, Image};
use relume::sim::scene::Scene;
use std::path::{Path, PathBuf};

const MAPS: [&str; 5] = ["city", "forest", "interior", "studio", "sunrise"];

fn em(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(format!("tests/data/envmaps/valid/{name}.exr"))
}

/// Relights block step 0 of `rec` against `map` with the fit `method`; returns the frame.
fn relit(dir: &Path, rec: &Path, map: &str, method: &str) -> (Image, serde_json::Value) {
    let out = dir.join(format!("out-{map}-{method}"));
    let text = format!(
        "[source]\nrecording = {rec:?}\n[basis]\nstage = \"ls253\"\nconditions = \"9+11\"\n\
         [demux]\nmode = \"block\"\nphase = \"labels\"\n[env]\nfile = {em:?}\n\
         [fit]\nmethod = \"{method}\"\n[output]\nsink = \"exr:{out}\"\nworkers = 2\n",
        em = em(map),
        out = out.display(),
    );
    let run = dir.join(format!("run-{map}-{method}.toml"));
    std::fs::write(&run, text).unwrap();
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_relume"))
        .arg("process")
        .arg(&run)
        .arg("--json")
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "{method}/{map}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let summary: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    (
        Image::read_exr(&out.join("frame.000000.exr")).unwrap(),
        summary,
    )
}

#[test]
fn process_joint_fit_relights_closer_to_the_truth_than_the_paper_fit() {
    let dir = tempfile::tempdir().unwrap();
    let mut scene = Scene::load("head").unwrap();
    scene.camera.width = 64;
    scene.camera.height = 64;
    let stage = relume::stage::load_stage("ls253").unwrap();
    let set = relume::sim::conditions::SetSpec::load("9+11")
        .unwrap()
        .build(&stage);
    // A still subject (every frame at scene time 0), one block step of the 20 conditions.
    let spec = CaptureSpec {
        frames: 20,
        fps: 1000.0,
        freeze_at: Some(0.0),
        write_exr: false,
        ..CaptureSpec::default()
    };
    let rec = dir.path().join("rec");
    write_capture(&scene, &stage, &set, &spec, &rec).unwrap();
    let mut logs = [0.0f64; 2];
    let mut wins = 0;
    for map in MAPS {
        let env = relume::cli::simulate::load_env(&em(map)).unwrap();
        let t = write_truth(&scene, &stage, &env, &[0.0], &dir.path().join("truth")).unwrap();
        let gt = Image::read_exr(&dir.path().join("truth").join(&t[0].file)).unwrap();
        let (joint, s) = relit(dir.path(), &rec, map, "joint");
        assert_eq!(s["output_frames"].as_u64(), Some(1), "{s}");
        let (paper, _) = relit(dir.path(), &rec, map, "paper");
        let (ej, ep) = (relative_rmse(&joint, &gt), relative_rmse(&paper, &gt));
        eprintln!("head/{map}: joint {ej:.4} paper {ep:.4}");
        assert!(ej.is_finite() && ep.is_finite());
        logs[0] += ej.ln();
        logs[1] += ep.ln();
        wins += usize::from(ej < ep);
    }
    let (gj, gp) = (
        (logs[0] / MAPS.len() as f64).exp(),
        (logs[1] / MAPS.len() as f64).exp(),
    );
    eprintln!("geometric mean: joint {gj:.4} paper {gp:.4}, joint better on {wins}/5");
    // The measure the joint fit was built to meet: the default (joint) fit's geometric-mean relit error below the paper
    // fit's (in `relume eval` on the head at 128²: 0.26–0.56 against 0.29–0.73 per map).
    assert!(gj < gp, "joint {gj} vs paper {gp}");
}

/// The joint fit reads the stage's cell solid angles, so they (and an EM's integral over the
/// cells) must be the same bits on any thread count: a chunked run's plan is compared byte for
/// byte with a second plan of the same input (`chunked_runs`), and rayon's fold/reduce used to split the
/// float sums by load.
#[test]
fn stage_cells_are_bit_identical_for_any_thread_count() {
    let on = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| {
                let stage = relume::stage::load_stage("ls253").unwrap();
                let em = relume::method::procedural_em(256);
                (stage.solid_angles.clone(), stage.integrate_env(&em))
            })
    };
    let (a, ea) = on(1);
    for t in [2, 3, 7] {
        let (b, eb) = on(t);
        assert!(
            a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()),
            "{t} threads"
        );
        assert!(
            ea.iter()
                .zip(&eb)
                .all(|(x, y)| (0..3).all(|k| x[k].to_bits() == y[k].to_bits())),
            "{t} threads"
        );
    }
}
