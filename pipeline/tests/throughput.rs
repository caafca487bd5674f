//! Throughput measurements at 1920x1080 (ignored by default; run with
//! `cargo test -p relume-pipeline --test throughput -- --ignored --nocapture`).

use half::f16;
use relume_pipeline::recording::ReplayForm;
use relume_pipeline::sink::{Display8, Y4mChroma, Y4mSink};
use relume_pipeline::{
    BufferPool, FrameMeta, Image, Label, Layout, OutputFrame, Recording, RecordingMeta,
    RecordingWriter, ReplaySource, Sink, Source,
};
use std::sync::Arc;
use std::time::Instant;

const W: usize = 1920;
const H: usize = 1080;

#[test]
#[ignore = "measurement; writes ~300 MB to a temp dir"]
fn fast_replay_throughput_1080p() {
    let dir = tempfile::tempdir().unwrap();
    let frames = 24u64;
    let mut w = RecordingWriter::create(
        dir.path(),
        RecordingMeta {
            width: W as u32,
            height: H as u32,
            fps: 600.0,
            conditions: (0..frames).map(|c| format!("c{c}")).collect(),
            tracking_period: None,
            write_exr: false,
            write_fast: true,
        },
    )
    .unwrap();
    let mut img = Image::<f16>::new(W, H, Layout::Planar);
    for (i, v) in img.data_mut().iter_mut().enumerate() {
        *v = f16::from_f32((i % 977) as f32 / 977.0);
    }
    for i in 0..frames {
        let m = FrameMeta {
            index: i,
            timestamp: i as f64 / 600.0,
            label: Label::Condition(i as u32),
        };
        w.push(&m, &img).unwrap();
    }
    w.finish().unwrap();
    let rec = Arc::new(Recording::open(dir.path()).unwrap());
    let pool = BufferPool::new(4);
    let passes = 5;
    let t = Instant::now();
    let mut n = 0u64;
    for _ in 0..passes {
        let mut src = ReplaySource::new(rec.clone(), ReplayForm::Fast, pool.clone());
        while let Some((_, f)) = src.next_frame().unwrap() {
            n += 1;
            std::hint::black_box(&f);
        }
    }
    let secs = t.elapsed().as_secs_f64();
    let bytes = n as f64 * (W * H * 6) as f64;
    println!(
        "fast replay 1920x1080 f16: {:.0} frames/s, {:.2} GB/s ({} frames, pool {:?})",
        n as f64 / secs,
        bytes / secs / 1e9,
        n,
        pool.stats()
    );
}

#[test]
#[ignore = "measurement"]
fn y4m_encode_throughput_1080p() {
    let mut img = Image::<f32>::new(W, H, Layout::Planar);
    for (i, v) in img.data_mut().iter_mut().enumerate() {
        *v = (i % 1013) as f32 / 700.0;
    }
    for chroma in [Y4mChroma::C444, Y4mChroma::C420Jpeg] {
        let mut sink = Y4mSink::to_writer(
            "null",
            Box::new(std::io::sink()),
            30.0,
            chroma,
            Display8::default(),
        );
        let frames = 20;
        let t = Instant::now();
        for k in 0..frames {
            sink.write(&OutputFrame {
                step: k,
                sequence: k,
                timestamp: 0.0,
                image: &img,
                attributes: &[],
            })
            .unwrap();
        }
        sink.finish().unwrap();
        println!(
            "y4m {chroma:?} 1920x1080: {:.1} frames/s",
            frames as f64 / t.elapsed().as_secs_f64()
        );
    }
}
