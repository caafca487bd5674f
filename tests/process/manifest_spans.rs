//! Time spans from a manifest are data, not trusted: a long span neither allocates a key
//! per 90° of spin, nor an unbounded smoother grid, nor panics the paced replay.

use relume::rotation::{euler_deg, RotationTrack};
use relume_pipeline::frame::{FrameMeta, Label};
use relume_pipeline::image::{Image, Layout};
use relume_pipeline::recording::{RecordingMeta, RecordingWriter};
use std::process::Command;

#[test]
fn a_fast_spin_over_a_huge_span_is_closed_form() {
    // 100 turns a second for 10^12 s was 4·10^14 keys (an allocation abort); now no keys at all.
    let track = RotationTrack::spin_y(36_000.0, 1e12);
    let q = track.at(0.25);
    assert!(q.angle_to(&euler_deg(9000.0 % 360.0, 0.0, 0.0)) < 1e-12);
    // Far into the run the angle is reduced to one turn before it becomes a rotation.
    let q = track.at(1e9 + 0.001);
    assert!(q.coords.iter().all(|v| v.is_finite()));
    assert!(q.angle_to(&euler_deg(36.0, 0.0, 0.0)) < 1e-3, "{q:?}");
}

/// A 9+11 recording of two cycles whose last frame is stamped `last_t` seconds.
fn recording(dir: &std::path::Path, last_t: f64) -> std::path::PathBuf {
    let stage = relume::stage::load_stage("ls253").unwrap();
    let set = relume::stage::SetSpec::load("9+11").unwrap().build(&stage);
    let names: Vec<String> = set.conditions.iter().map(|c| c.name.clone()).collect();
    let n = names.len() as u64;
    let rec = dir.join("rec");
    let mut wr = RecordingWriter::create(
        &rec,
        RecordingMeta {
            width: 4,
            height: 4,
            fps: 100.0,
            conditions: names,
            tracking_period: None,
            write_exr: false,
            write_fast: true,
        },
    )
    .unwrap();
    for k in 0..2 * n {
        let img: Image<half::f16> = Image::new(4, 4, Layout::Planar);
        let t = if k == 2 * n - 1 {
            last_t
        } else {
            k as f64 / 100.0
        };
        wr.push(
            &FrameMeta {
                index: k,
                timestamp: t,
                label: Label::Condition((k % n) as u32),
            },
            &img,
        )
        .unwrap();
    }
    wr.finish().unwrap();
    rec
}

fn process(
    dir: &std::path::Path,
    rec: &std::path::Path,
    extra: &str,
    temporal: &str,
) -> (Option<i32>, String) {
    let run = dir.join("run.toml");
    std::fs::write(
        &run,
        format!(
            "[source]\nrecording = {rec:?}\n{extra}[basis]\nstage = \"ls253\"\nconditions = \"9+11\"\n[fit]\nwork_width = 8\ntemporal = \"{temporal}\"\n[output]\nsink = \"exr:{}\"\n",
            dir.join("out").display(),
        ),
    )
    .unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_relume"))
        .arg("process")
        .arg(&run)
        .output()
        .unwrap();
    (
        o.status.code(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

#[test]
fn the_smoother_refuses_an_unbounded_grid_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let rec = recording(dir.path(), 1e12);
    let (code, err) = process(dir.path(), &rec, "", "smoother");
    assert_eq!(code, Some(2), "an input error exits 2: {err}");
    assert!(
        err.contains("smoother") && err.contains("at most") && err.contains("causal"),
        "{err}"
    );
    assert!(
        !err.contains("panicked") && !err.contains("memory allocation"),
        "{err}"
    );
}

#[test]
fn a_paced_replay_of_a_span_beyond_any_duration_does_not_panic() {
    // 1e300 s does not fit a Duration: the pacing skips that wait instead of panicking, the
    // demuxer counts the gap, and the causal weight track restarts at the far step instead of
    // fitting every grid point up to it. The run completes: the first cycle is written.
    let dir = tempfile::tempdir().unwrap();
    let rec = recording(dir.path(), 1e300);
    let (code, err) = process(dir.path(), &rec, "realtime = true\n", "causal");
    assert_eq!(code, Some(0), "{err}");
    assert!(err.contains("frames: 40 in"), "{err}");
}
