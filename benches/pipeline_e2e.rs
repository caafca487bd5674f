//! Benchmark: end-to-end `relume process` at 1920x1080, N = 20 (9 SH + 11 local lights), f16 basis
//! frames replayed from the fast form of a recording, sliding and block demux, to the Y4M and EXR
//! sinks: output fps and where the time goes per stage. Run: `cargo bench --bench pipeline_e2e`
//! (writes a ~1 GB recording into a temporary directory; set RELUME_BENCH_CYCLES to change it).

use half::f16;
use relume::process::{build_and_run, Overrides, RunFile};
use relume_pipeline::frame::{FrameMeta, Label};
use relume_pipeline::image::{Image, Layout};
use relume_pipeline::recording::{RecordingMeta, RecordingWriter};

fn main() {
    let (w, h) = (1920usize, 1080usize);
    let cycles: u64 = std::env::var("RELUME_BENCH_CYCLES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(3);
    let stage = relume::sim::cli::load_stage("ls253").unwrap();
    let set = relume::sim::conditions::SetSpec::load("9+11")
        .unwrap()
        .build(&stage);
    let names: Vec<String> = set.conditions.iter().map(|c| c.name.clone()).collect();
    let n = names.len() as u64;
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("rec");
    let fps = 1000.0;
    let mut wr = RecordingWriter::create(
        &rec,
        RecordingMeta {
            width: w as u32,
            height: h as u32,
            fps,
            conditions: names,
            tracking_period: None,
            write_exr: false,
            write_fast: true,
        },
    )
    .unwrap();
    for k in 0..cycles * n {
        let mut img: Image<f16> = Image::new(w, h, Layout::Planar);
        for (i, v) in img.data_mut().iter_mut().enumerate() {
            *v = f16::from_f32(((i as u64 * 7 + k * 13) % 1000) as f32 / 1000.0);
        }
        wr.push(
            &FrameMeta {
                index: k,
                timestamp: k as f64 / fps,
                label: Label::Condition((k % n) as u32),
            },
            &img,
        )
        .unwrap();
    }
    wr.finish().unwrap();
    println!(
        "machine: {} threads, 1920x1080, N = {n}, {} frames from the fast form",
        rayon::current_num_threads(),
        cycles * n
    );
    for mode in ["sliding", "block"] {
        for sink in ["y4m", "exr"] {
            let out = match sink {
                "y4m" => format!("y4m:{}", dir.path().join("o.y4m").display()),
                _ => format!("exr:{}", dir.path().join(format!("exr-{mode}")).display()),
            };
            let rf = dir.path().join("run.toml");
            std::fs::write(&rf, format!("[source]\nrecording = {rec:?}\nform = \"fast\"\n[basis]\nstage = \"ls253\"\nconditions = \"9+11\"\n[demux]\nmode = \"{mode}\"\n[env]\nspin_deg_per_s = 30.0\n[output]\nsink = \"{out}\"\nworkers = 2\nqueue = 4\n")).unwrap();
            let o = build_and_run(
                RunFile::load(&rf).unwrap(),
                &rf,
                &Overrides::default(),
                Default::default(),
            )
            .unwrap();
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
            println!(
                "{mode:>7} -> {sink}: {} steps, output {:.1} fps, input {:.1} fps | {}",
                s.output_frames,
                m.output_fps,
                m.input_fps,
                stages.join(", ")
            );
        }
    }
}
