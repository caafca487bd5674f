//! Benchmark: end-to-end `relume process` at 1920x1080, N = 20 (9 SH + 11 local lights), f16 basis
//! frames replayed from the fast form of a recording, sliding and block demux, to the Y4M and EXR
//! sinks (Y4M 4:4:4, Y4M 4:2:0, EXR half ZIP): output fps, where the time goes per stage, and the
//! bandwidth bound: the bytes one output frame moves at the triad's rate measured in the same run.
//! On the RGB path relight reads N planar f16 frames and writes an f32 frame, the sink reads it,
//! the source writes the new frame. Y4M 4:2:0 takes the detail-form path (`y4m420`: each new frame
//! converted once, relight reads N forms of 1.75 f16 planes and writes 1.5 bytes a pixel of 8-bit
//! planes, the sink reads them); `y4m420rgb` runs the same sink on the RGB path
//! (`build_and_run_rgb`), the previous path, in the same run. The goals: ≥ 60 fps sliding →
//! Y4M 4:2:0, ≥ 30 fps sliding → EXR.
//! Run: `cargo bench --bench pipeline_e2e` (writes a ~1 GB recording into a temporary directory;
//! set RELUME_BENCH_CYCLES to change it, RELUME_BENCH_SINKS=y4m420,exr to choose sinks,
//! RELUME_BENCH_MODES=sliding to choose demux modes).

use relume::process::{build_and_run, build_and_run_rgb, Overrides, RunFile};
use relume_pipeline::image::{Image, Layout};
use relume_pipeline::recording::write_cycling;

fn main() {
    let (w, h) = (1920usize, 1080usize);
    let cycles: u64 = std::env::var("RELUME_BENCH_CYCLES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(3);
    let stage = relume::stage::load_stage("ls253").unwrap();
    let set = relume::sim::conditions::SetSpec::load("9+11")
        .unwrap()
        .build(&stage);
    let names: Vec<String> = set.conditions.iter().map(|c| c.name.clone()).collect();
    let n = names.len() as u64;
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("rec");
    write_cycling(&rec, (w as u32, h as u32), names, cycles).unwrap();
    let triad = triad_bw();
    let plane = (w * h) as f64;
    // Per output frame in sliding mode: N f16 frames read, one f32 frame written by relight and
    // read by the sink, one f16 frame written by the source (sink output not counted).
    let bytes = n as f64 * plane * 6.0 + 2.0 * plane * 12.0 + plane * 6.0;
    // The detail-form path: N forms read (3.5 B/px each), the 8-bit planes written and read
    // (1.5 B/px each), the new frame written by the source (6), read by the conversion (6), its
    // form written (3.5).
    let bytes_form = n as f64 * plane * 3.5 + 2.0 * plane * 1.5 + plane * (6.0 + 6.0 + 3.5);
    println!(
        "machine: {} threads, 1920x1080, N = {n}, {} frames from the fast form; triad {:.2} GB/s; \
         sliding moves {:.0} MB per output frame on the RGB path: bandwidth bound {:.1} fps; \
         {:.0} MB on the 4:2:0 detail-form path: bound {:.1} fps",
        rayon::current_num_threads(),
        cycles * n,
        triad / 1e9,
        bytes / 1e6,
        triad / bytes,
        bytes_form / 1e6,
        triad / bytes_form
    );
    sinks_alone(w, h, dir.path());
    let sinks =
        std::env::var("RELUME_BENCH_SINKS").unwrap_or_else(|_| "y4m,y4m420,y4m420rgb,exr".into());
    let modes = std::env::var("RELUME_BENCH_MODES").unwrap_or_else(|_| "sliding,block".into());
    for mode in modes.split(',') {
        for sink in sinks.split(',') {
            let out = match sink {
                "y4m" => format!("y4m:{}", dir.path().join("o.y4m").display()),
                "y4m420" | "y4m420rgb" => {
                    format!("y4m420:{}", dir.path().join("o.y4m").display())
                }
                _ => format!("exr:{}", dir.path().join(format!("exr-{mode}")).display()),
            };
            let rf = dir.path().join("run.toml");
            std::fs::write(&rf, format!("[source]\nrecording = {rec:?}\nform = \"fast\"\n[basis]\nstage = \"ls253\"\nconditions = \"9+11\"\n[demux]\nmode = \"{mode}\"\n[env]\nspin_deg_per_s = 30.0\n[output]\nsink = \"{out}\"\nworkers = 2\nqueue = 4\ndetail_form = {}\n", sink == "y4m420")).unwrap();
            let go = if sink == "y4m420rgb" {
                build_and_run_rgb
            } else {
                build_and_run
            };
            let (cpu0, wall0) = (cpu_seconds(), std::time::Instant::now());
            let o = go(
                RunFile::load(&rf).unwrap(),
                &rf,
                &Overrides::default(),
                Default::default(),
            )
            .unwrap();
            let busy = (cpu_seconds() - cpu0) / wall0.elapsed().as_secs_f64();
            let s = &o.summary;
            let m = &s.metrics;
            let stages: Vec<String> = m
                .stages
                .iter()
                .map(|st| {
                    format!(
                        "{} {:.1} ms ({:.0}%)",
                        st.name,
                        st.mean_ms,
                        st.utilisation * 100.0
                    )
                })
                .collect();
            let y = &s.ycc420;
            let form = if y.enabled {
                format!(
                    " | detail form: {} frames converted, {:.1} ms each, {} steps encoded, {} RGB; sliding bound {:.1} fps",
                    y.frames_converted, y.convert_mean_ms, y.steps_encoded, y.steps_rgb,
                    triad / bytes_form
                )
            } else {
                format!(" | RGB path, sliding bound {:.1} fps", triad / bytes)
            };
            println!(
                "{mode:>7} -> {sink}: {} steps, output {:.1} fps, input {:.1} fps, latency p99 {:.0} ms, {busy:.2} of {} cores busy (plan included) | {}{form}",
                s.output_frames,
                m.output_fps,
                m.input_fps,
                m.latency.p99_ms,
                rayon::current_num_threads(),
                stages.join(", ")
            );
        }
    }
}

/// This process's user + system CPU time in seconds (`/proc/self/stat`, at the usual 100 ticks
/// a second; 0 where there is no procfs).
fn cpu_seconds() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    // Fields after the parenthesised command name: state is field 3, utime 14, stime 15.
    let rest = stat.rsplit_once(')').map_or("", |(_, r)| r);
    let f: Vec<f64> = rest
        .split_whitespace()
        .map(|v| v.parse().unwrap_or(0.0))
        .collect();
    f.get(11)
        .zip(f.get(12))
        .map_or(0.0, |(u, s)| (u + s) / 100.0)
}

/// STREAM-like triad bandwidth (bytes/s, 3 arrays of 64 MiB, no write-allocate counted), median
/// of 7, on rayon's pool.
fn triad_bw() -> f64 {
    use rayon::prelude::*;
    let len = 16 << 20;
    let b: Vec<f32> = (0..len).map(|i| (i % 97) as f32).collect();
    let c: Vec<f32> = (0..len).map(|i| (i % 89) as f32).collect();
    let mut a = vec![0.0f32; len];
    let mut ts: Vec<f64> = (0..8)
        .map(|_| {
            let t = std::time::Instant::now();
            a.par_chunks_mut(1 << 16)
                .zip(b.par_chunks(1 << 16))
                .zip(c.par_chunks(1 << 16))
                .for_each(|((a, b), c)| {
                    for i in 0..a.len() {
                        a[i] = b[i] + 1.5 * c[i];
                    }
                });
            t.elapsed().as_secs_f64()
        })
        .collect();
    ts.sort_by(f64::total_cmp);
    (3 * len * 4) as f64 / ts[4]
}

fn median_ms(mut f: impl FnMut()) -> f64 {
    f();
    let mut ts: Vec<f64> = (0..7)
        .map(|_| {
            let t = std::time::Instant::now();
            f();
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    ts.sort_by(f64::total_cmp);
    ts[3]
}

/// Each sink writing one 1080p frame alone (all threads free), median of 7, beside the exr
/// crate's own ZIP writer (level 4, per-pixel closure) as the baseline, with the file sizes.
fn sinks_alone(w: usize, h: usize, dir: &std::path::Path) {
    use relume_pipeline::sink::{open_sink, Display8, OutputFrame};
    let mut img: Image<f32> = Image::new(w, h, Layout::Planar);
    for (i, v) in img.data_mut().iter_mut().enumerate() {
        *v = ((i * 7) % 1000) as f32 / 1000.0 * (1.0 + (i % 13) as f32 * 0.01);
    }
    let frame = OutputFrame {
        step: 0,
        sequence: 0,
        timestamp: 0.0,
        image: &img,
        attributes: &[],
    };
    let mut line = Vec::new();
    for spec in ["y4m", "y4m420", "exr"] {
        let target = match spec {
            "exr" => format!("exr:{}", dir.join("alone").display()),
            s => format!("{s}:{}", dir.join("alone.y4m").display()),
        };
        let mut sink = open_sink(&target, 30.0, Display8::default(), false).unwrap();
        line.push(format!(
            "{spec} {:.1} ms",
            median_ms(|| sink.write(&frame).unwrap())
        ));
    }
    // Baseline for the 8-bit sinks: the two-pass 4:2:0 encode the Y4M sink used before the one-pass encode
    // (a full-frame 8-bit RGB buffer, then the matrix and the chroma average on one thread).
    let enc = relume_pipeline::sink::Encode8::new(Display8::default());
    let (mut rgb, mut planes) = (Vec::new(), Vec::new());
    let two_pass = median_ms(|| {
        relume_pipeline::sink::encode_420_two_pass(&enc, &img, &mut rgb, &mut planes);
    });
    let one_pass = median_ms(|| {
        relume_pipeline::sink::to_ycbcr_planes(
            &enc,
            &img,
            relume_pipeline::sink::Y4mChroma::C420Jpeg,
            &mut planes,
        );
    });
    line.push(format!(
        "y4m420 encode alone {one_pass:.1} ms, baseline: two-pass y4m420 encode {two_pass:.1} ms"
    ));
    let ours = std::fs::metadata(dir.join("alone/frame.000000.exr")).map_or(0, |m| m.len());
    let base = dir.join("crate-zip.exr");
    let crate_ms = median_ms(|| {
        use exr::prelude::*;
        let px = SpecificChannels::rgb(|p: Vec2<usize>| {
            let [r, g, b] = img.get(p.x(), p.y());
            (f16::from_f32(r), f16::from_f32(g), f16::from_f32(b))
        });
        let layer = Layer::new(
            (w, h),
            LayerAttributes::default(),
            Encoding::SMALL_LOSSLESS,
            px,
        );
        exr::image::Image::from_layer(layer)
            .write()
            .to_file(&base)
            .unwrap();
    });
    let theirs = std::fs::metadata(&base).map_or(0, |m| m.len());
    println!(
        "sinks alone, one 1080p frame: {} | baseline: exr crate ZIP writer {crate_ms:.1} ms; EXR size ours {:.1} MB vs crate {:.1} MB ({:.2}x)",
        line.join(", "),
        ours as f64 / 1e6,
        theirs as f64 / 1e6,
        ours as f64 / theirs.max(1) as f64
    );
}
