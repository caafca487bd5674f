//! Report section 7, throughput: the relight kernel against a STREAM-like triad, the simulator's
//! cost per effect, `relume process` fps per sink on a recorded capture, and what accuracy costs
//! in time ([`super::pareto`]).

use super::common::{kernel_size, synthetic};
use super::{num, time_ms, Ctx, Section, Table};
use crate::relight::relight;
use crate::sim::conditions::SetSpec;
use crate::sim::render::Renderer;
use crate::sim::scene::Effects;
use anyhow::Context;
use rayon::prelude::*;
use std::time::Instant;

/// A STREAM-like triad `a = b + s·c` over rayon chunks: (array length, median ms, GB/s moved).
fn triad(ctx: &Ctx) -> (usize, f64, f64) {
    let len = if ctx.quick { 1 << 20 } else { 32 << 20 };
    let bv: Vec<f32> = (0..len).map(|i| (i % 97) as f32).collect();
    let cv: Vec<f32> = (0..len).map(|i| (i % 89) as f32).collect();
    let mut av = vec![0.0f32; len];
    let chunk = 1 << 16;
    let t_triad = time_ms(ctx.reps.max(3), || {
        av.par_chunks_mut(chunk)
            .zip(bv.par_chunks(chunk))
            .zip(cv.par_chunks(chunk))
            .for_each(|((a, b), c)| {
                for i in 0..a.len() {
                    a[i] = b[i] + 1.5 * c[i];
                }
            });
    });
    let gbps = (3 * len * 4) as f64 / (t_triad * 1e-3) / 1e9;
    (len, t_triad, gbps)
}

/// The relight kernel on synthetic f32 and f16 photographs against the triad measured first.
fn kernel_table(ctx: &Ctx) -> anyhow::Result<Table> {
    let (w, h, n) = kernel_size(ctx);
    let (len, t_triad, triad) = triad(ctx);
    let (sp, coefs) = synthetic(w, h, n);
    let sp16 = sp.to_f16()?;
    let mut out = vec![0.0f32; w * h * 3];
    let mut t = Table::new(
        &format!(
            "Relight kernel at {w}×{h}, N = {n}, vs triad ({} MiB arrays). {}",
            (4 * len) >> 20,
            ctx.caption()
        ),
        &["kernel", "ms/frame", "GB/s", "fraction of triad", "fps"],
    );
    t.push(vec![
        "triad".into(),
        num(t_triad),
        num(triad),
        "1".into(),
        "-".into(),
    ]);
    for (name, p) in [("relight f32", &sp), ("relight f16", &sp16)] {
        let ms = time_ms(ctx.reps.max(3), || relight(p, &coefs, &mut out));
        let gb = (p.bytes() + w * h * 12) as f64 / (ms * 1e-3) / 1e9;
        t.push(vec![
            name.into(),
            num(ms),
            num(gb),
            num(gb / triad),
            num(1e3 / ms),
        ]);
    }
    Ok(t)
}

/// The simulator-cost configurations: no effect, each effect alone, and the scene's own list
/// (motion off throughout).
fn effect_configs(listed: Effects) -> [(&'static str, Effects); 7] {
    let none = Effects {
        noise: false,
        motion: false,
        exposure: false,
        ..Effects::default()
    };
    let listed = Effects {
        motion: false,
        ..listed
    };
    [
        ("none", none),
        (
            "shadows",
            Effects {
                shadows: true,
                ..none
            },
        ),
        (
            "specular",
            Effects {
                specular: true,
                ..none
            },
        ),
        (
            "subsurface",
            Effects {
                subsurface: true,
                ..none
            },
        ),
        (
            "interreflection (4 samples) + shadows",
            Effects {
                interreflection: true,
                shadows: true,
                ..none
            },
        ),
        (
            "antialias (4 rays per pixel)",
            Effects {
                antialias: true,
                ..none
            },
        ),
        ("the scene's list", listed),
    ]
}

/// Time to render the scene's OLAT stack at a small size with each effect configuration.
fn simulator_cost_table(ctx: &Ctx) -> Table {
    let res = if ctx.quick { 12 } else { 32 };
    let mut s0 = ctx.scene.clone();
    s0.camera.width = res;
    s0.camera.height = res;
    let mut t = Table::new(
        &format!(
            "OLAT stack of `{}` at {res}×{res} px, {} LEDs. {}",
            ctx.scene.name,
            ctx.stage.len(),
            ctx.caption()
        ),
        &["effects", "ms", "µs per LED·pixel", "vs none"],
    );
    let mut base = f64::NAN;
    for (name, e) in effect_configs(ctx.scene.effects) {
        let mut s = s0.clone();
        s.effects = e;
        s.interreflection.samples = 4;
        s.antialias.samples = 4;
        let ms = time_ms(ctx.reps, || {
            Renderer::new(&s, &ctx.stage, 0.0).render_olat()
        });
        if base.is_nan() {
            base = ms;
        }
        t.push(vec![
            name.into(),
            num(ms),
            num(ms * 1e3 / (res * res * ctx.stage.len()) as f64),
            num(ms / base),
        ]);
    }
    t
}

/// 7. Throughput: relight vs triad, simulator cost by effect, pipeline fps by sink.
///
/// # Errors
/// Capture or pipeline errors.
pub fn throughput(ctx: &Ctx) -> anyhow::Result<Section> {
    let mut sec = Section::new(
        "7. Throughput",
        "Relighting reads every basis photograph once, so its limit is memory bandwidth: it is compared with a STREAM-like triad `a = b + s·c` measured in the same run (bytes moved / time; arrays far larger than the caches in the full report). Simulator cost: rendering the scene's OLAT stack with each effect alone. Pipeline: `relume process` on a capture recorded by the simulator into a temporary directory.",
    );
    sec.tables.push(kernel_table(ctx)?);
    sec.tables.push(simulator_cost_table(ctx));
    match pipeline_fps(ctx) {
        Ok(t) => sec.tables.push(t),
        Err(e) => sec.notes.push(format!("Pipeline fps not measured: {e:#}")),
    }
    // What accuracy costs in time (pareto.rs).
    match super::pareto::section_parts(ctx) {
        Ok((t, plot)) => {
            sec.tables.push(t);
            sec.plots.push(plot);
        }
        Err(e) => sec
            .notes
            .push(format!("Accuracy-cost plot not measured: {e:#}")),
    }
    Ok(sec)
}

/// `relume process` on a capture the simulator records into a temporary directory: wall time and
/// input/output fps per sink (EXR, PNG, Y4M).
fn pipeline_fps(ctx: &Ctx) -> anyhow::Result<Table> {
    use crate::process::{
        build_and_run, BasisCfg, EnvCfg, OutputCfg, Overrides, RunFile, SourceCfg,
    };
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos());
    let dir = std::env::temp_dir().join(format!("relume-report-{}-{nanos}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let result = (|| -> anyhow::Result<Table> {
        // The run file names the EM by path: the first shared EM, written next to the capture.
        let em_file = super::ems::write(&ctx.ems[0].0, &dir)?;
        let set = SetSpec::load("9+11")?.build(&ctx.stage);
        let cycles = if ctx.quick { 2 } else { 6 };
        let spec = crate::sim::capture::CaptureSpec {
            frames: (cycles * set.conditions.len()) as u64,
            ..Default::default()
        };
        let rec = dir.join("capture");
        crate::sim::capture::write_capture(&ctx.scene, &ctx.stage, &set, &spec, &rec)?;
        let mut t = Table::new(
            &format!("`relume process` on a recorded capture ({} frames, {} steps of 9+11, {}×{} px, offline, 2 workers; wall time includes loading the EM file and building the basis). {}", spec.frames, cycles, ctx.scene.camera.width, ctx.scene.camera.height, ctx.machine.line(ctx.reps.clamp(1, 3))),
            &["sink", "wall ms", "input fps", "output fps", "written"],
        );
        for (name, sink) in [
            ("exr", format!("exr:{}", dir.join("exr").display())),
            ("png", format!("png:{}", dir.join("png").display())),
            ("y4m", format!("y4m:{}", dir.join("out.y4m").display())),
        ] {
            let mut walls = vec![];
            let mut last = None;
            for _ in 0..ctx.reps.clamp(1, 3) {
                let run = RunFile {
                    source: SourceCfg {
                        recording: Some(rec.clone()),
                        ..SourceCfg::default()
                    },
                    basis: BasisCfg {
                        stage: ctx.stage_name.clone(),
                        conditions: "9+11".into(),
                    },
                    env: EnvCfg {
                        file: Some(em_file.clone()),
                        ..EnvCfg::default()
                    },
                    output: OutputCfg {
                        sink: sink.parse().map_err(anyhow::Error::msg)?,
                        ..OutputCfg::default()
                    },
                    ..RunFile::default()
                };
                let t0 = Instant::now();
                let o = build_and_run(
                    run,
                    &dir.join("report-run.toml"),
                    &Overrides::default(),
                    relume_pipeline::run::StopFlag::new(),
                )?;
                walls.push(t0.elapsed().as_secs_f64() * 1e3);
                last = Some(o.summary);
            }
            let ms = super::median(&mut walls);
            let s = last.context("no run")?;
            t.push(vec![
                name.into(),
                num(ms),
                num(s.input_frames as f64 / (ms * 1e-3)),
                num(s.output_frames as f64 / (ms * 1e-3)),
                s.output_frames.to_string(),
            ]);
        }
        Ok(t)
    })();
    let _ = std::fs::remove_dir_all(&dir);
    result
}
