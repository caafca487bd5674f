//! Benchmark: what motion compensation adds per output frame, N = 20 planar f16
//! photographs, at 256² and 1080p: the Horn–Schunck flow between two tracking frames (at full,
//! half or quarter resolution), moving it to the step's instant, the warps of the reference
//! warp (one photograph to the newest tracking frame, the relit frame to the step) and the
//! direct compensated relight, against the plain relight measured in the same run. Sliding
//! demux computes one flow per tracking period (21 frames) and, with the reference warp, warps
//! each photograph about twice; block demux one flow and N photo warps per output frame.
//! Goal: at most 10 ms added per output frame at 1080p on 2 cores (sliding, flow at reduced
//! resolution). Run: `cargo bench --bench motion`.
//!
//! Then the same cost end to end: `relume process` at 1080p, sliding demux to a Y4M file, on a
//! synthetic recording of a texture that turns (a horizontal shift growing across the frame, as
//! on a turning head) with a tracking frame every 21, uncompensated and compensated (eighth and
//! quarter flow): output fps in each, and the added ms per frame as the difference of the
//! frame times, in one run. `RELUME_BENCH_E2E=0` skips it (it writes a ~2 GB recording into a
//! temporary directory), `RELUME_BENCH_PARTS=0` the parts; `RELUME_BENCH_PERIODS` sets its
//! length (default 10 periods).

use relume::process::{build_and_run, Overrides, RunFile};
use relume::report::motion::cost_ms;
use relume_pipeline::frame::Label;
use relume_pipeline::recording::{write_synthetic, RecordingMeta};

fn main() {
    if std::env::var("RELUME_BENCH_PARTS").as_deref() != Ok("0") {
        parts();
    }
    if std::env::var("RELUME_BENCH_E2E").as_deref() != Ok("0") {
        end_to_end();
    }
}

/// The parts, at 256² and 1080p.
fn parts() {
    let reps = 5;
    println!("rayon threads: {}", rayon::current_num_threads());
    println!(
        "{:>10} {:>5} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8} | {:>10} {:>10} {:>10} {:>10}",
        "size",
        "flow",
        "flow",
        "upsamp",
        "inst.grd",
        "inst.px",
        "photo",
        "batch",
        "relit",
        "direct",
        "plain",
        "ref/slid",
        "dir/slid",
        "ref/block",
        "dir/block"
    );
    for &(w, h, scale) in &[
        (256, 256, 1),
        (256, 256, 2),
        (1920, 1080, 2),
        (1920, 1080, 4),
        (1920, 1080, 8),
    ] {
        let c = cost_ms(w, h, scale, reps);
        println!(
            "{:>10} {:>5} {:>8.2} {:>8.2} {:>8.2} {:>8.2} {:>8.2} {:>8.2} {:>8.2} {:>8.2} {:>8.2} | {:>10.2} {:>10.2} {:>10.2} {:>10.2}",
            format!("{w}x{h}"),
            format!("1/{scale}"),
            c.flow,
            c.upsample,
            c.shift_grid,
            c.shift_full,
            c.photo_warp,
            c.photo_batch,
            c.out_warp,
            c.direct,
            c.plain,
            c.reference_sliding(),
            c.direct_sliding(),
            c.reference_block(),
            c.direct_block()
        );
    }
    println!("ms, medians of {reps}; columns after | are the added ms per output frame (sums of the parts)");
    println!("goal: ref/slid (the default warp, sliding) <= 10 ms at 1920x1080");
}

/// `relume process` at 1080p with and without compensation (see the module comment).
fn end_to_end() {
    let (w, h) = (1920usize, 1080usize);
    let periods: u64 = std::env::var("RELUME_BENCH_PERIODS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(10);
    let stage = relume::stage::load_stage("ls253").unwrap();
    let set = relume::sim::conditions::SetSpec::load("9+11")
        .unwrap()
        .build(&stage);
    let names: Vec<String> = set.conditions.iter().map(|c| c.name.clone()).collect();
    let n = names.len() as u64;
    let period = n + 1;
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("rec");
    let meta = RecordingMeta {
        width: w as u32,
        height: h as u32,
        fps: 1000.0,
        conditions: names,
        tracking_period: Some(period as u32),
        write_exr: false,
        write_fast: true,
    };
    let plane = w * h;
    // One row of the texture per frame, shifted by up to 0.5 px a frame (30 px over 60
    // frames across the frame's right side): lit differently per condition, flat-lit in the
    // tracking frames.
    write_synthetic(
        &rec,
        meta,
        periods * period,
        |k| {
            if k % period == 0 {
                Label::Tracking
            } else {
                Label::Condition(((k % period) - 1) as u32)
            }
        },
        |k, i| {
            let (ch, p) = (i / plane, i % plane);
            let (x, y) = ((p % w) as f32, (p / w) as f32);
            let shift = 0.5 * k as f32 * (0.25 + 0.75 * x / w as f32);
            let light = if k % period == 0 {
                1.0
            } else {
                0.6 + 0.04 * (k % period) as f32
            };
            let t = 1.0 + 0.4 * ((x - shift) * 0.05).sin() * (y * 0.04).cos();
            light * t * (1.0 + 0.1 * ch as f32)
        },
    )
    .unwrap();
    println!(
        "end to end: relume process, 1920x1080, N = {n}, {} frames ({periods} periods of {period}), sliding -> y4m, 2 workers",
        periods * period
    );
    let mut base_ms = None;
    for (label, motion) in [
        ("none", "compensate = \"none\""),
        (
            "tracking, eighth (= auto)",
            "compensate = \"tracking\"\nflow_resolution = \"eighth\"",
        ),
        (
            "tracking, quarter",
            "compensate = \"tracking\"\nflow_resolution = \"quarter\"",
        ),
    ] {
        let out = dir.path().join("o.y4m");
        let rf = dir.path().join("run.toml");
        std::fs::write(
            &rf,
            format!(
                "[source]\nrecording = {rec:?}\nform = \"fast\"\n[basis]\nstage = \"ls253\"\nconditions = \"9+11\"\n\
                 [demux]\nmode = \"sliding\"\n[env]\nspin_deg_per_s = 30.0\n[fit]\nmethod = \"paper\"\n\
                 [output]\nsink = \"y4m:{}\"\nworkers = 2\nqueue = 4\n[motion]\n{motion}\n",
                out.display()
            ),
        )
        .unwrap();
        let o = build_and_run(
            RunFile::load(&rf).unwrap(),
            &rf,
            &Overrides::default(),
            Default::default(),
        )
        .unwrap();
        let m = &o.summary.metrics;
        let frame_ms = 1000.0 / m.output_fps;
        let total_ms = o.summary.output_frames as f64 * frame_ms;
        // The first period's steps have no flow behind them: the added time is spread over
        // the compensated steps.
        let steps = o.motion.map_or(0, |t| t.steps).max(1) as f64;
        let added = base_ms.map_or(String::new(), |b: f64| {
            format!(
                ", added {:.2} ms a frame, {:.2} ms a compensated step",
                frame_ms - b,
                (total_ms - b * o.summary.output_frames as f64) / steps
            )
        });
        base_ms.get_or_insert(frame_ms);
        let counts = o.motion.map_or(String::new(), |t| {
            format!(
                " | {} steps compensated, {} without flow, {} flows, {} photographs aligned",
                t.steps, t.steps_without_flow, t.flows, t.aligned_photos
            )
        });
        println!(
            "{label:>26}: {} frames, output {:.1} fps ({frame_ms:.2} ms a frame{added}){counts}",
            o.summary.output_frames, m.output_fps
        );
    }
}
