//! End to end: a simulated moving capture is recorded, replayed through `relume process` (the
//! library entry point and the real binary), and the outputs are read back by independent
//! decoders (ffprobe for Y4M, the `exr` crate and OpenEXR's `exrheader` for EXR). The checks by
//! outside programs are separate tests, ignored by default (`needs ffmpeg`, `needs openexr`):
//! `cargo test --release --test process -- --ignored needs_ffmpeg needs_openexr` runs them, and
//! fails, never passes, when a program is missing.

use relume::process::{build_and_run, Overrides, RunFile};
use relume::sim::capture::{write_capture, CaptureSpec};
use relume::sim::conditions::SetSpec;
use relume::sim::scene::Scene;
use relume_pipeline::run::{RunSummary, StopFlag};
use std::path::{Path, PathBuf};
use std::process::Command;

const STAGE: &str = "ls156";
const SET: &str = "4+6";

/// A 24x24 moving sphere capture: `cycles` cycles of the 4+6 set, optional tracking frames.
fn capture(dir: &Path, cycles: u64, tracking: Option<u32>) -> usize {
    let mut scene = Scene::load("head").expect("built-in scene");
    scene.camera.width = 24;
    scene.camera.height = 24;
    let stage = relume::stage::load_stage(STAGE).unwrap();
    let set = SetSpec::load(SET).unwrap().build(&stage);
    let n = set.conditions.len();
    let period = tracking.map_or(n as u64, |t| t as u64);
    let spec = CaptureSpec {
        frames: cycles * period,
        fps: 240.0,
        tracking_period: tracking,
        write_exr: true,
        write_fast: true,
        ..Default::default()
    };
    write_capture(&scene, &stage, &set, &spec, dir).expect("capture");
    n
}

fn run_file(dir: &Path, rec: &Path, extra: &str) -> PathBuf {
    let p = dir.join("run.toml");
    std::fs::write(
        &p,
        format!("[source]\nrecording = {rec:?}\n[basis]\nstage = \"{STAGE}\"\nconditions = \"{SET}\"\n[env]\nspin_deg_per_s = 45.0\n{extra}\n"),
    )
    .unwrap();
    p
}

fn have(tool: &str) -> bool {
    Command::new(tool).arg("-version").output().is_ok()
        || Command::new(tool).arg("--help").output().is_ok()
}

/// A 4-cycle block replay to Y4M through the library entry point; the Y4M file and the run's
/// summary, after checking its counts: one step per complete cycle, the accounting balanced.
fn block_replay_to_y4m(d: &Path) -> (PathBuf, RunSummary) {
    let rec = d.join("rec");
    let n = capture(&rec, 4, None);
    let y4m = d.join("out.y4m");
    let rf = run_file(
        d,
        &rec,
        &format!("[output]\nsink = \"y4m:{}\"\n", y4m.display()),
    );
    let out = build_and_run(
        RunFile::load(&rf).unwrap(),
        &rf,
        &Overrides::default(),
        StopFlag::new(),
    )
    .unwrap();
    let s = out.summary;
    s.check_accounting().unwrap();
    assert_eq!(s.input_frames, 4 * n as u64);
    assert_eq!(s.time_steps, 4, "block mode: one step per complete cycle");
    assert_eq!(s.output_frames, s.time_steps - s.skipped_steps);
    (y4m, s)
}

#[test]
fn block_replay_to_y4m_writes_one_step_per_cycle_and_balances() {
    let d = tempfile::tempdir().unwrap();
    block_replay_to_y4m(d.path());
}

#[test]
#[ignore = "needs ffmpeg (ffprobe): apt-get install -y ffmpeg; .ci/run runs it with --ignored"]
fn block_replay_to_y4m_decodes_with_ffprobe_and_counts_match_needs_ffmpeg() {
    let d = tempfile::tempdir().unwrap();
    let (y4m, s) = block_replay_to_y4m(d.path());
    // An independent decoder; missing, it fails the test (CI installs it), never skips it.
    assert!(
        have("ffprobe"),
        "ffprobe is not on PATH: install Debian's ffmpeg package (.ci/run does)"
    );
    {
        let o = Command::new("ffprobe")
            .args([
                "-v",
                "error",
                "-count_frames",
                "-select_streams",
                "v:0",
                "-show_entries",
                "stream=nb_read_frames",
                "-of",
                "csv=p=0",
            ])
            .arg(&y4m)
            .output()
            .unwrap();
        let count: u64 = String::from_utf8_lossy(&o.stdout)
            .trim()
            .parse()
            .expect("ffprobe frame count");
        assert_eq!(count, s.output_frames);
    }
}

/// A 3-cycle sliding replay to an EXR sequence through the library entry point; the frame files
/// in order, after checking the step count, the accounting, and that the `exr` crate reads every
/// frame back with its `relume.weights` attribute and finite pixels.
fn sliding_replay_to_exr(d: &Path) -> Vec<PathBuf> {
    let rec = d.join("rec");
    let n = capture(&rec, 3, None);
    let outdir = d.join("exr");
    let rf = run_file(
        d,
        &rec,
        &format!(
            "[demux]\nmode = \"sliding\"\n[output]\nsink = \"exr:{}\"\n",
            outdir.display()
        ),
    );
    let out = build_and_run(
        RunFile::load(&rf).unwrap(),
        &rf,
        &Overrides::default(),
        StopFlag::new(),
    )
    .unwrap();
    let s = &out.summary;
    s.check_accounting().unwrap();
    // Sliding: one step per frame once every condition has been seen.
    assert_eq!(s.time_steps, (3 * n - (n - 1)) as u64);
    let mut files: Vec<_> = std::fs::read_dir(&outdir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "exr"))
        .collect();
    files.sort();
    assert_eq!(files.len() as u64, s.output_frames);
    for f in &files {
        let img =
            exr::prelude::read_all_flat_layers_from_file(f).expect("exr crate reads the frame");
        let attrs = &img.layer_data[0].attributes.other;
        assert!(
            attrs.keys().any(|k| k == "relume.weights"),
            "{f:?} lacks relume.weights"
        );
        let px = &img.layer_data[0].channel_data.list[0].sample_data;
        assert!(px.values_as_f32().all(|v| v.is_finite()));
    }
    files
}

#[test]
fn sliding_replay_to_exr_reads_back_with_attributes() {
    let d = tempfile::tempdir().unwrap();
    sliding_replay_to_exr(d.path());
}

#[test]
#[ignore = "needs openexr (exrheader): apt-get install -y openexr; .ci/run runs it with --ignored"]
fn sliding_replay_to_exr_reads_back_with_exrheader_needs_openexr() {
    let d = tempfile::tempdir().unwrap();
    let files = sliding_replay_to_exr(d.path());
    assert!(
        have("exrheader"),
        "exrheader is not on PATH: install Debian's openexr package (.ci/run does)"
    );
    {
        let o = Command::new("exrheader").arg(&files[0]).output().unwrap();
        assert!(
            o.status.success(),
            "exrheader failed: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        let text = String::from_utf8_lossy(&o.stdout);
        assert!(
            text.contains("framesPerSecond") && text.contains("chromaticities"),
            "{text}"
        );
    }
}

#[test]
fn identity_edits_are_bit_identical_and_removing_a_light_changes_the_frames() {
    let d = tempfile::tempdir().unwrap();
    let rec = d.path().join("rec");
    capture(&rec, 2, None);
    let frames = |edits: &[&str], name: &str| -> Vec<Vec<f32>> {
        let outdir = d.path().join(name);
        let rf = run_file(
            d.path(),
            &rec,
            &format!("[output]\nsink = \"exr:{}\"\n", outdir.display()),
        );
        let ov = Overrides {
            edits: edits.iter().map(|s| s.to_string()).collect(),
            ..Default::default()
        };
        build_and_run(RunFile::load(&rf).unwrap(), &rf, &ov, StopFlag::new()).unwrap();
        let mut files: Vec<_> = std::fs::read_dir(&outdir)
            .unwrap()
            .map(|e| e.unwrap().path())
            .collect();
        files.sort();
        files
            .iter()
            .map(|f| {
                let img = exr::prelude::read_all_flat_layers_from_file(f).unwrap();
                img.layer_data[0]
                    .channel_data
                    .list
                    .iter()
                    .flat_map(|c| c.sample_data.values_as_f32().collect::<Vec<_>>())
                    .collect()
            })
            .collect()
    };
    let base = frames(&[], "base");
    let same = frames(
        &[
            "light=L0:scale=1",
            "light=L1:widen=0",
            "light=L2:exponent=1",
        ],
        "same",
    );
    assert_eq!(base, same, "identity edits must not change a bit");
    let removed = frames(
        &["light=L0:remove", "light=L1:remove", "light=L2:remove"],
        "removed",
    );
    assert_ne!(base, removed);
    let sum = |v: &Vec<Vec<f32>>| -> f64 { v.iter().flatten().map(|&x| x as f64).sum() };
    assert!(
        sum(&removed) < sum(&base),
        "removing lights must not add light"
    );
}

#[test]
fn run_file_errors_name_the_field_and_mismatched_captures_are_refused() {
    let d = tempfile::tempdir().unwrap();
    let rec = d.path().join("rec");
    capture(&rec, 1, None);
    let rf = run_file(d.path(), &rec, "[output]\nsink = \"exr:x\"\nworkrs = 3\n");
    let e = RunFile::load(&rf).unwrap_err().to_string();
    assert!(e.contains("workrs") && e.contains("run.toml"), "{e}");
    let rf = run_file(d.path(), &rec, "[fit]\nlambda = -1\n");
    let e = RunFile::load(&rf).unwrap_err().to_string();
    assert!(e.contains("fit.lambda"), "{e}");
    // The capture used 4+6; naming 9+11 is refused before anything is written.
    let p = d.path().join("wrong.toml");
    std::fs::write(&p, format!("[source]\nrecording = {rec:?}\n[basis]\nstage = \"{STAGE}\"\nconditions = \"9+11\"\n[output]\nsink = \"exr:{}\"\n", d.path().join("never").display())).unwrap();
    let e = build_and_run(
        RunFile::load(&p).unwrap(),
        &p,
        &Overrides::default(),
        StopFlag::new(),
    )
    .err()
    .expect("mismatch refused")
    .to_string();
    assert!(e.contains("conditions") && e.contains("rec"), "{e}");
    assert!(!d.path().join("never").exists());
}

#[test]
fn the_binary_replays_with_tracking_frames_and_prints_a_balanced_summary() {
    let d = tempfile::tempdir().unwrap();
    let rec = d.path().join("rec");
    let n = capture(&rec, 3, Some(11));
    assert_eq!(n, 10);
    let rf = run_file(
        d.path(),
        &rec,
        &format!(
            "[output]\nsink = \"exr:{}\"\n[fit]\ntemporal = \"smoother\"\nlambda = 2.0\n",
            d.path().join("o").display()
        ),
    );
    let o = Command::new(env!("CARGO_BIN_EXE_relume"))
        .arg("process")
        .arg(&rf)
        .arg("--json")
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let g = |k: &str| v[k].as_u64().unwrap();
    assert_eq!(g("input_frames"), 33);
    assert_eq!(
        g("input_frames"),
        g("used_frames") + g("dropped_frames") + g("rejected_frames")
    );
    assert_eq!(g("output_frames"), g("time_steps") - g("skipped_steps"));
    assert_eq!(g("time_steps"), 3);
}

#[test]
fn shipped_run_files_parse_and_validate() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/runs");
    let mut n = 0;
    for e in std::fs::read_dir(&dir).unwrap() {
        let p = e.unwrap().path();
        if p.extension().is_some_and(|x| x == "toml") {
            RunFile::load(&p).unwrap_or_else(|e| panic!("{}: {e:#}", p.display()));
            n += 1;
        }
    }
    assert!(n >= 4, "one example per use");
}

/// Regression: `env.yaw_deg` used to be dropped when the run also named a spin or rotation keys.
#[test]
fn fixed_yaw_composes_with_spin_and_keys() {
    use relume::process::{weight_track, CaptureBasis, EnvCfg};
    let stage = relume::stage::load_stage(STAGE).unwrap();
    let cb = CaptureBasis::new(&stage, SetSpec::load(SET).unwrap().build(&stage)).unwrap();
    let track = |env: EnvCfg| {
        let run = RunFile {
            env,
            ..Default::default()
        };
        weight_track(&run, &cb, 0.1, 0.0, Some(1.0))
            .unwrap()
            .at(0.0, None)
    };
    let yaw_only = track(EnvCfg {
        yaw_deg: 40.0,
        ..Default::default()
    });
    let yaw_and_spin = track(EnvCfg {
        yaw_deg: 40.0,
        spin_deg_per_s: Some(90.0),
        ..Default::default()
    });
    let spin_only = track(EnvCfg {
        spin_deg_per_s: Some(90.0),
        ..Default::default()
    });
    // At t = 0 the spin has not turned yet: the yaw alone decides.
    assert_eq!(yaw_only.rotation, yaw_and_spin.rotation);
    assert_eq!(yaw_only.weights, yaw_and_spin.weights);
    assert_ne!(yaw_and_spin.rotation, spin_only.rotation);
    // Rotation keys (yaw 30° at t = 0 to 90° at t = 1, both about +Y): the fixed yaw adds to
    // them, so at every t the track is the plain yaw 40° + the keys' yaw at t (30° + 60°·t).
    let key = |t: f64, yaw: f64| relume::rotation::RotationKey {
        t,
        yaw_deg: Some(yaw),
        euler_deg: None,
        quaternion: None,
        axis: None,
        angle_deg: None,
    };
    let keyed = |t: f64| {
        let run = RunFile {
            env: EnvCfg {
                yaw_deg: 40.0,
                rotation: vec![key(0.0, 30.0), key(1.0, 90.0)],
                ..Default::default()
            },
            ..Default::default()
        };
        weight_track(&run, &cb, 0.1, 0.0, Some(1.0))
            .unwrap()
            .at(t, None)
    };
    for t in [0.0, 0.5, 1.0] {
        let got = keyed(t).rotation;
        let want = track(EnvCfg {
            yaw_deg: 40.0 + 30.0 + 60.0 * t,
            ..Default::default()
        })
        .rotation;
        // The same rotation (a quaternion and its negation are one rotation).
        let dot: f64 = got.iter().zip(&want).map(|(a, b)| a * b).sum();
        assert!((dot.abs() - 1.0).abs() < 1e-9, "t {t}: {got:?} vs {want:?}");
    }
}
