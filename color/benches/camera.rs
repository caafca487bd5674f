//! Single-core timings of the camera model at 1080p: `CameraModel::convert` of RGB 16-bit codes
//! and of non-integer codes under each transfer (linear, sRGB, Rec.709, a 4096-entry LUT), and
//! the Malvar–He–Cutler demosaic; best of several runs. Run:
//! `cargo bench -p relume-color --bench camera`.

use half::f16;
use relume_color::camera::{CameraModel, Lut1d, Transfer};
use relume_color::demosaic::{demosaic_mhc, CfaPattern};
use std::fmt::Write as _;

/// A three-component `.cube` 1D LUT of `values` over `domain`.
fn cube(values: &[f32], domain: (f32, f32)) -> String {
    let mut s = format!(
        "TITLE \"bench\"\nLUT_1D_SIZE {}\nDOMAIN_MIN {a} {a} {a}\nDOMAIN_MAX {b} {b} {b}\n\n",
        values.len(),
        a = domain.0,
        b = domain.1
    );
    for v in values {
        writeln!(s, "{v} {v} {v}").unwrap();
    }
    s
}

/// The best of `runs` single-threaded runs of `f`, in milliseconds.
fn best_ms(runs: usize, mut f: impl FnMut() + Send) -> f64 {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    pool.install(|| {
        (0..runs)
            .map(|_| {
                let t = std::time::Instant::now();
                f();
                t.elapsed().as_secs_f64() * 1e3
            })
            .fold(f64::INFINITY, f64::min)
    })
}

fn main() {
    let (w, h) = (1920, 1080);
    let n = w * h;
    let mut state = 0x9E37_79B9_7F4A_7C15u64;
    let frame: Vec<f32> = (0..3 * n)
        .map(|_| {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 48) as f32
        })
        .collect();
    let curve: Vec<f32> = (0..4096).map(|i| (i as f32 / 4095.0).powf(2.2)).collect();
    let lut = Lut1d::parse_cube(&cube(&curve, (0.0, 1.0)), "t.cube").unwrap();
    let mut out = vec![f16::ZERO; 3 * n];
    for (name, transfer) in [
        ("linear", Transfer::Linear),
        ("srgb", Transfer::Srgb),
        ("rec709", Transfer::Rec709),
        ("lut", Transfer::Lut(lut)),
    ] {
        let model = CameraModel::new(256.0, 65000.0, 1.0, transfer).unwrap();
        let ms = best_ms(10, || {
            model.convert(&frame, 3, &mut out).unwrap();
        });
        println!("convert 1920x1080 RGB 16-bit codes, {name}: {ms:.2} ms");
        let floats: Vec<f32> = frame.iter().map(|&c| c + 0.5).collect();
        let ms = best_ms(3, || {
            model.convert(&floats, 3, &mut out).unwrap();
        });
        println!("convert 1920x1080 RGB non-integer codes, {name}: {ms:.2} ms");
    }
    let mosaic: Vec<f32> = frame[..n].to_vec();
    let mut rgb = vec![0.0f32; 3 * n];
    let ms = best_ms(10, || {
        demosaic_mhc(&mosaic, w, h, CfaPattern::Rggb, &mut rgb)
    });
    println!("demosaic_mhc 1920x1080: {ms:.2} ms");
}
