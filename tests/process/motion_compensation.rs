//! Motion compensation. A head turn captured time-multiplexed is relit by
//! `relume process` without and with `[motion] compensate = "tracking"`, and compared with the
//! same run on a capture whose subject is frozen at the step's instant
//! (`relume::report::motion::measure_case`, which the report's motion section uses too).

use relume::process::config::{FlowResolution, WarpMode};
use relume::report::motion::{
    measure_case, motion_scene, region_errors, silhouette_band, sliding_case, PIXEL_SAMPLES,
};
use relume::sim::scene::Scene;
use std::path::PathBuf;

/// The built-in head at `px`², its pixels integrating their area as the report's are.
fn scene(px: usize) -> Scene {
    motion_scene(
        &Scene::load("head").expect("built-in head"),
        px,
        PIXEL_SAMPLES,
    )
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("relume-motion-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

#[test]
fn compensation_halves_the_ghosting_of_a_120_deg_per_s_head_turn() {
    let dir = tmp("turn");
    // Flow at full resolution: at 160² px the face's features are a few pixels wide.
    let m = measure_case(
        &scene(160),
        120.0,
        1000.0,
        FlowResolution::Full,
        &[WarpMode::Reference, WarpMode::Direct],
        false,
        &dir,
    )
    .unwrap();
    let _ = std::fs::remove_dir_all(&dir);
    eprintln!(
        "none {:?}\nreference, direct {:?}\nfallback % {:?}",
        m.none, m.tracking, m.fallback_pct
    );
    // The goal: compensation (the default, reference warp) cuts the 120 °/s head
    // turn's relit error at least in half over the whole image. The direct warp (one
    // resampling of each of 20 photographs along a flow moved by up to a period) is held to
    // half away from the silhouette, and to a smaller whole-image error than no compensation.
    let [reference, direct] = [m.tracking[0], m.tracking[1]];
    assert!(
        reference.whole <= 0.5 * m.none.whole,
        "reference warp, whole image: compensated {} vs none {}",
        reference.whole,
        m.none.whole
    );
    assert!(
        reference.rest <= 0.5 * m.none.rest && direct.rest <= 0.5 * m.none.rest,
        "away from the silhouette: reference {}, direct {} vs none {}",
        reference.rest,
        direct.rest,
        m.none.rest
    );
    assert!(
        direct.whole < m.none.whole,
        "direct warp, whole image: compensated {} vs none {}",
        direct.whole,
        m.none.whole
    );
}

#[test]
fn sliding_reference_warp_reuses_each_aligned_photograph_and_agrees_with_the_direct_warp() {
    let dir = tmp("sliding");
    let m = sliding_case(&scene(96), 360.0, 1000.0, &dir).unwrap();
    let _ = std::fs::remove_dir_all(&dir);
    let [none, reference, direct] = &m.images;
    let [tr, td] = m.totals;
    eprintln!("reference {tr:?}\ndirect {td:?}\nphotos {}", m.photos);
    assert!(tr.steps > 0 && tr.steps == td.steps, "{tr:?} vs {td:?}");
    // Each photograph is warped once for each tracking pair whose steps use it: a sliding
    // step's 20 photographs span at most 21 frames, so at most two pairs (the bound), far below
    // the direct warp's 20 per step.
    assert!(
        tr.aligned_photos <= 2 * m.photos,
        "{} photographs warped for {} captured",
        tr.aligned_photos,
        m.photos
    );
    assert!(tr.aligned_photos > 0);
    // The two warps align the same content: they differ by less than half of what the motion
    // changes (the reference warp resamples twice, the direct warp once).
    let band = silhouette_band(direct, 3);
    let d_warps = region_errors(reference, direct, &band).whole;
    let d_motion = region_errors(none, direct, &band).whole;
    eprintln!("reference vs direct {d_warps}, none vs direct {d_motion}");
    assert!(
        d_warps <= 0.5 * d_motion,
        "reference vs direct {d_warps}, none vs direct {d_motion}"
    );
}

#[test]
fn compensation_leaves_a_static_subject_unchanged() {
    let dir = tmp("static");
    let m = measure_case(
        &scene(64),
        0.0,
        1000.0,
        FlowResolution::Half,
        &[WarpMode::Reference, WarpMode::Direct],
        false,
        &dir,
    )
    .unwrap();
    let _ = std::fs::remove_dir_all(&dir);
    // Within 1e-3 relative (the bound compensation was built to): a static subject's tracking frames are
    // identical, so the flow is zero and every photograph is sampled where it was taken.
    let band = silhouette_band(&m.images[1], 3);
    for (im, warp) in m.images[2..].iter().zip(["reference", "direct"]) {
        let d = region_errors(im, &m.images[1], &band);
        assert!(
            d.whole <= 1e-3,
            "{warp}: static subject changed by {} relative",
            d.whole
        );
    }
    // And the uncompensated run of a static subject is its frozen run.
    assert!(
        m.none.whole <= 1e-3,
        "static none vs frozen: {}",
        m.none.whole
    );
}

fn relume() -> std::process::Command {
    std::process::Command::new(env!("CARGO_BIN_EXE_relume"))
}

#[test]
fn compensation_without_tracking_frames_is_refused_before_any_frame() {
    let dir = tmp("notrack");
    std::fs::create_dir_all(&dir).unwrap();
    let rec = dir.join("rec");
    let st = relume()
        .args([
            "capture", "--scene", "sphere", "--frames", "20", "--no-exr", "--out",
        ])
        .arg(&rec)
        .status()
        .unwrap();
    assert!(st.success());
    let run = dir.join("run.toml");
    std::fs::write(
        &run,
        format!(
            "[source]\nrecording = {rec:?}\n[basis]\nstage = \"ls253\"\nconditions = \"9+11\"\n[output]\nsink = \"exr:{}\"\n[motion]\ncompensate = \"tracking\"\n",
            dir.join("out").display()
        ),
    )
    .unwrap();
    let o = relume().arg("process").arg(&run).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("[motion] compensate") && err.contains("--tracking-period 21"),
        "{err}"
    );
    assert!(
        !dir.join("out").exists() || std::fs::read_dir(dir.join("out")).unwrap().next().is_none()
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn capture_writes_ground_truth_frames_and_refuses_them_without_an_em() {
    let dir = tmp("truth");
    std::fs::create_dir_all(&dir).unwrap();
    let rec = dir.join("rec");
    let em = relume::report::motion::studio_em();
    let o = relume()
        .args([
            "capture",
            "--scene",
            "sphere",
            "--frames",
            "4",
            "--no-exr",
            "--yaw-speed",
            "90",
            "--truth-at",
            "0.0,0.01",
            "--truth-env",
        ])
        .arg(&em)
        .arg("--out")
        .arg(&rec)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let list: Vec<relume::sim::capture::TruthFrame> =
        serde_json::from_str(&std::fs::read_to_string(rec.join("truth/truth.json")).unwrap())
            .unwrap();
    assert_eq!(list.len(), 2);
    for f in &list {
        let img = relume::sim::image::Image::read_exr(&rec.join("truth").join(&f.file)).unwrap();
        assert!(img.mean_luminance() > 0.0);
    }
    let o = relume()
        .args([
            "capture",
            "--scene",
            "sphere",
            "--frames",
            "4",
            "--truth-at",
            "0.0",
            "--out",
        ])
        .arg(dir.join("rec2"))
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--truth-env"));
    let _ = std::fs::remove_dir_all(&dir);
}
