//! `relume demo`: the main job on built-in defaults, no files needed.

use super::fit::{run_fit, settings, FitArgs};
use crate::envmap::io;
use crate::method::procedural_em;
use anyhow::{bail, Context, Result};

/// The demo's performance: at least one cycle of its 20 conditions (9 + 11), at most a minute at
/// its 240 fps (each frame of the moving head is rendered).
const DEMO_FRAMES: std::ops::RangeInclusive<u64> = 20..=14_400;

/// `relume demo`: every stage of the product on built-in inputs (the procedural EM, the built-in
/// scene, stage and condition set), writing only into `out`, so it runs from any directory.
pub fn demo(out: &std::path::Path, frames: u64, fit: &FitArgs) -> Result<()> {
    use super::eval as simeval;
    use crate::sim::{capture, conditions::SetSpec, scene::Scene};
    if !DEMO_FRAMES.contains(&frames) {
        bail!(
            "--frames {frames}: allowed range is {}..={} (one cycle of the 20 conditions to a minute at 240 fps)",
            DEMO_FRAMES.start(),
            DEMO_FRAMES.end()
        );
    }
    settings(fit)?;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    // 1. The fit table on the built-in EM.
    let em = procedural_em(512);
    println!("== 1. factorise + fit (relume fit)");
    run_fit(
        &em,
        "built-in procedural EM (sky + sun + window)",
        fit,
        None,
    )?;
    let em_path = out.join("builtin_em.exr");
    io::write_exr(&em_path, &em, false)?;
    // 2. The simulated subject relit three ways against the ground truth (paper Fig. 1).
    println!("\n== 2. relit subject vs ground truth (relume eval)");
    let png = out.join("comparison.png");
    simeval::run_eval(&simeval::EvalArgs {
        scene: "head".into(),
        stage: "ls253".into(),
        env: em_path.clone(),
        settings: crate::sim::eval::EvalSettings::default(),
        json: false,
        png: Some(png.clone()),
    })?;
    println!(
        "  wrote {} (labelled: SH only | local only | paper fit | default fit | ceiling | ground truth)",
        png.display()
    );
    // The same with the stated camera sensor: the ranking can change with noise.
    simeval::run_eval(&simeval::EvalArgs {
        scene: "head".into(),
        stage: "ls253".into(),
        env: em_path.clone(),
        settings: crate::sim::eval::EvalSettings {
            noise: Some(crate::sim::render::SensorNoise::default()),
            ..Default::default()
        },
        json: false,
        png: None,
    })?;
    // 3. A recorded time-multiplexed performance, relit by the streaming pipeline.
    println!(
        "\n== 3. record a moving performance and relight it (relume capture + relume process)"
    );
    let rec = out.join("capture");
    if rec.exists() {
        std::fs::remove_dir_all(&rec).with_context(|| format!("clearing {}", rec.display()))?;
    }
    let mut scene = Scene::load("head")?;
    scene.camera.width = 128;
    scene.camera.height = 128;
    let stage = crate::stage::load_stage("ls253")?;
    let set = SetSpec::load("9+11")?.build(&stage);
    let spec = capture::CaptureSpec {
        frames,
        fps: 240.0,
        write_exr: false,
        write_fast: true,
        ..Default::default()
    };
    capture::write_capture(&scene, &stage, &set, &spec, &rec)?;
    let relit = out.join("relit");
    let run = crate::process::RunFile {
        source: crate::process::SourceCfg {
            recording: Some(rec.clone()),
            ..Default::default()
        },
        demux: crate::process::DemuxCfg {
            mode: crate::process::Assembly::Sliding,
            ..Default::default()
        },
        basis: crate::process::BasisCfg {
            stage: "ls253".into(),
            conditions: "9+11".into(),
        },
        env: crate::process::EnvCfg {
            file: Some(em_path),
            spin_deg_per_s: Some(120.0),
            ..Default::default()
        },
        fit: crate::process::FitCfg::default(),
        output: crate::process::OutputCfg {
            sink: format!("png:{}", relit.display())
                .parse()
                .map_err(anyhow::Error::msg)?,
            ..Default::default()
        },
        ..Default::default()
    };
    let o = crate::process::build_and_run(
        run,
        std::path::Path::new("(built-in demo run)"),
        &Default::default(),
        relume_pipeline::run::StopFlag::new(),
    )?;
    o.summary.check_accounting().context("run accounting")?;
    println!("{}", o.summary);
    println!(
        "  wrote {} relit frames to {} (EM turning at 120 deg/s, joint fit calibrated on the capture)",
        o.summary.output_frames,
        relit.display()
    );
    Ok(())
}
