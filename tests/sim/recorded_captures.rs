//! Recorded time-multiplexed captures: written through the pipeline's `RecordingWriter`, replayed
//! through its reader into the same frames (up to the f16 storage), on the documented schedule,
//! deterministic for a seed.

use half::f16;
use relume::sim::capture::{render_frame, write_capture, CaptureSpec};
use relume::sim::conditions::SetSpec;
use relume::sim::scene::Scene;
use relume::stage::load_stage;
use relume_pipeline::{BufferPool, Label, Recording, ReplayForm};

#[test]
fn a_recorded_capture_of_the_moving_head_replays_into_the_same_frames() {
    let mut scene = Scene::load("head").unwrap();
    scene.camera.width = 40;
    scene.camera.height = 32;
    scene.effects.noise = true;
    scene.noise.seed = 11;
    let stage = load_stage("ls156").unwrap();
    let set = SetSpec::load("4+6").unwrap().build(&stage); // 11 conditions
    let n = set.conditions.len();
    let spec = CaptureSpec {
        frames: 30,
        fps: 60.0,
        tracking_period: Some(n as u32 + 1),
        drop: vec![5],
        ..CaptureSpec::default()
    };
    let dir = tempfile::tempdir().unwrap();
    let rec_dir = dir.path().join("rec");
    let summary = write_capture(&scene, &stage, &set, &spec, &rec_dir).unwrap();
    assert!(
        !summary.from_olat && summary.rendered_frames == 30,
        "moving: every frame rendered"
    );

    let rec = Recording::open(&rec_dir).unwrap();
    assert_eq!(rec.len(), 30);
    assert_eq!(rec.manifest().conditions.len(), n);
    let pool = BufferPool::<f16>::new(4);
    let mut prev_tracking: Option<Vec<f16>> = None;
    for k in 0..30usize {
        let (want_meta, want) = render_frame(&scene, &stage, &set, &spec, k as u64, None);
        for form in [ReplayForm::Fast, ReplayForm::Exr] {
            let (meta, frame) = rec.read_frame(k, form, &pool).unwrap();
            assert_eq!(meta, want_meta);
            let np = frame.pixels();
            for (i, p) in want.data.iter().enumerate() {
                for (c, v) in p.iter().enumerate() {
                    assert_eq!(
                        frame.data()[c * np + i],
                        f16::from_f32(*v),
                        "frame {k} px {i} ch {c}"
                    );
                }
            }
        }
        // Schedule: tracking frame every N+1 frames, then conditions 0..N-1.
        let expect = if k % (n + 1) == 0 {
            Label::Tracking
        } else {
            Label::Condition((k % (n + 1) - 1) as u32)
        };
        assert_eq!(want_meta.label, expect);
        assert!((want_meta.timestamp - k as f64 / 60.0).abs() < 1e-12);
        if want_meta.label == Label::Tracking {
            let (_, f) = rec.read_frame(k, ReplayForm::Fast, &pool).unwrap();
            let v = f.data().to_vec();
            if let Some(p) = &prev_tracking {
                assert_ne!(p, &v, "the head moved between tracking frames");
            }
            prev_tracking = Some(v);
        }
    }
    // The dropped frame has no light: only noise around zero.
    let mean5 = want_mean(&scene, &stage, &set, &spec, 5);
    let mean6 = want_mean(&scene, &stage, &set, &spec, 6);
    assert!(mean5.abs() < 1e-3 && mean6 > 1e-3, "{mean5} {mean6}");

    // Deterministic: the same capture again gives byte-identical fast files.
    let rec2 = dir.path().join("rec2");
    write_capture(&scene, &stage, &set, &spec, &rec2).unwrap();
    assert_eq!(
        std::fs::read(rec_dir.join("frames.rlf")).unwrap(),
        std::fs::read(rec2.join("frames.rlf")).unwrap()
    );
}

fn want_mean(
    scene: &Scene,
    stage: &relume::sim::stage::Stage,
    set: &relume::sim::conditions::ConditionSet,
    spec: &CaptureSpec,
    k: u64,
) -> f64 {
    render_frame(scene, stage, set, spec, k, None)
        .1
        .mean_luminance()
}

#[test]
fn a_static_capture_is_formed_from_one_olat_stack() {
    let mut scene = Scene::load("sphere").unwrap();
    scene.camera.width = 24;
    scene.camera.height = 24;
    let stage = load_stage("ls156").unwrap();
    let set = SetSpec::load("4+6").unwrap().build(&stage);
    let spec = CaptureSpec {
        frames: 12,
        fps: 120.0,
        ..CaptureSpec::default()
    };
    let dir = tempfile::tempdir().unwrap();
    let s = write_capture(&scene, &stage, &set, &spec, &dir.path().join("r")).unwrap();
    assert!(s.from_olat && s.rendered_frames == 0);
    let rec = Recording::open(dir.path().join("r")).unwrap();
    assert_eq!(rec.frame_meta(3).unwrap().label, Label::Condition(3));
    let n = set.conditions.len() as u32;
    assert_eq!(rec.frame_meta(11).unwrap().label, Label::Condition(11 % n));
}

/// `relume capture --size WxH` records at that size instead of the scene camera's (the README's
/// quick-start captures use it); a malformed or out-of-range size exits 2 with the allowed form.
#[test]
fn capture_size_overrides_the_scene_camera_and_bad_sizes_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let run = |size: &str, out: &str| {
        std::process::Command::new(env!("CARGO_BIN_EXE_relume"))
            .args([
                "capture",
                "--scene",
                "sphere",
                "--stage",
                "ls156",
                "--conditions",
                "4+6",
            ])
            .args(["--frames", "3", "--no-exr", "--size", size, "--out"])
            .arg(dir.path().join(out))
            .output()
            .unwrap()
    };
    let o = run("24x16", "ok");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let rec = Recording::open(dir.path().join("ok")).unwrap();
    assert_eq!((rec.manifest().width, rec.manifest().height), (24, 16));
    for bad in ["24", "0x16", "24x", "x", "9000x16", "24x16x2", "axb"] {
        let o = run(bad, bad);
        assert_eq!(o.status.code(), Some(2), "--size {bad:?}");
        let e = String::from_utf8_lossy(&o.stderr);
        assert!(e.contains("WIDTHxHEIGHT"), "--size {bad:?}: {e}");
    }
}
