//! the EXR sink's parallel ZIP writer (`sink/exr_zip.rs`) writes files the `exr` crate
//! reads back to exactly the half-float rounding of every sample, over several blocks with a
//! partial last block, in compressible and incompressible (noise) frames, planar and interleaved;
//! the result is the same as the crate's own (PIZ) writer gives. The one-pass Y'CbCr encode is
//! checked against the two-pass encode in the sink module's unit tests.

use half::f16;
use relume_pipeline::recording::read_exr_frame;
use relume_pipeline::sink::{ExrCompression, ExrSequenceSink};
use relume_pipeline::{BufferPool, Image, Layout, OutputFrame, Sink};

fn frame(w: usize, h: usize, layout: Layout, noise: bool) -> Image<f32> {
    let mut img = Image::<f32>::new(w, h, layout);
    let mut s = 0x9e37_79b9_u32;
    for y in 0..h {
        for x in 0..w {
            let rgb = if noise {
                [0, 1, 2].map(|_| {
                    s ^= s << 13;
                    s ^= s >> 17;
                    s ^= s << 5;
                    (s % 60000) as f32 / 1000.0 - 10.0
                })
            } else {
                [x as f32 / w as f32 * 4.0, y as f32 / h as f32, 0.25]
            };
            img.set(x, y, rgb);
        }
    }
    img
}

fn write_read(img: &Image<f32>, compression: ExrCompression) -> Image<half::f16> {
    let dir = tempfile::tempdir().unwrap();
    let mut sink = ExrSequenceSink::new(dir.path(), "f", 24.0)
        .unwrap()
        .compression(compression);
    sink.write(&OutputFrame {
        step: 3,
        sequence: 0,
        timestamp: 0.0,
        image: img,
        attributes: &[],
    })
    .unwrap();
    sink.finish().unwrap();
    read_exr_frame(&dir.path().join("f.000003.exr"), 0, &BufferPool::new(1)).unwrap()
}

#[test]
fn parallel_zip_writer_round_trips_every_sample_to_half_precision() {
    // 41 lines = two full 16-line blocks and a partial one; odd width.
    let (w, h) = (37, 41);
    for layout in [Layout::Planar, Layout::Interleaved] {
        for noise in [false, true] {
            let img = frame(w, h, layout, noise);
            let zip = write_read(&img, ExrCompression::Zip);
            let piz = write_read(&img, ExrCompression::Piz);
            for y in 0..h {
                for x in 0..w {
                    // Exact: ZIP is lossless, so the file holds the f16 rounding of each sample.
                    let want = img.get(x, y).map(|v| f16::from_f32(v).to_f32());
                    assert_eq!(zip.get(x, y), want, "({x},{y}) {layout:?} noise {noise}");
                    assert_eq!(piz.get(x, y), want, "PIZ ({x},{y})");
                }
            }
        }
    }
}
