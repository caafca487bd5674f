//! Benchmark: the relight kernel at 1920x1080, N = 20, against a STREAM-like triad measured in the
//! same run and on the same thread count (bytes moved per second), for f32, f16 and u16 basis
//! photographs (interleaved) and the pipeline's planar f16 frames, on 1 thread and on all threads.
//! Each line prints the frame time, the bytes the kernel must move, the bandwidth-bound frame
//! time those bytes take at the triad's rate, and the ratio. The goal: ≥ 0.85 of the triad.
//! Run: `cargo bench --bench relight`.

use half::f16;
use rayon::prelude::*;
use relume::relight::{relight, relight_photo_at_a_time, relight_planar_f16, relight_u16};
use std::time::Instant;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn time<F: FnMut()>(reps: usize, mut f: F) -> f64 {
    f();
    median(
        (0..reps)
            .map(|_| {
                let t = Instant::now();
                f();
                t.elapsed().as_secs_f64()
            })
            .collect(),
    )
}

/// STREAM-like triad a = b + s*c over arrays far larger than the caches (3 x 128 MiB); bytes/s
/// counted as STREAM does (3 arrays, no write-allocate).
fn triad(reps: usize) -> f64 {
    let len = 32 << 20;
    let b: Vec<f32> = (0..len).map(|i| (i % 97) as f32).collect();
    let c: Vec<f32> = (0..len).map(|i| (i % 89) as f32).collect();
    let mut a = vec![0.0f32; len];
    let chunk = 1 << 16;
    let t = time(reps, || {
        a.par_chunks_mut(chunk)
            .zip(b.par_chunks(chunk))
            .zip(c.par_chunks(chunk))
            .for_each(|((a, b), c)| {
                for i in 0..a.len() {
                    a[i] = b[i] + 1.5 * c[i];
                }
            })
    });
    (3 * len * 4) as f64 / t
}

/// The reduced relight for 4:2:0 outputs: the full path (relight the planar RGB frame,
/// then the Y4M sink's 4:2:0 encode) against the detail form (relight luma + block means fused
/// with the encode), time per output frame on all threads, and the detail form's error against
/// the full path on a scene with colour edges inside the 2×2 blocks and chromatic coefficients.
fn four_two_zero(w: usize, h: usize, n: usize, coefs: &[[f32; 3]], bw: f64) {
    use relume::relight::ycc::{detail_bytes, relight_encode_420, to_detail_form, DetailPhoto};
    use relume_pipeline::sink::{to_ycbcr_planes, Display8, Encode8, Y4mChroma};
    let plane = w * h;
    let photos = relume::report::pareto::scene(w, h, n);
    let enc = Encode8::new(Display8::default());
    let inputs: Vec<&[f16]> = photos.iter().map(Vec::as_slice).collect();
    let mut full = relume_pipeline::Image::<f32>::new(w, h, relume_pipeline::Layout::Planar);
    let mut want = Vec::new();
    let t_full = time(9, || {
        relight_planar_f16(&inputs, coefs, plane, full.data_mut()).expect("relight");
        to_ycbcr_planes(&enc, &full, Y4mChroma::C420Jpeg, &mut want);
    });
    let mut forms = vec![DetailPhoto::default(); n];
    let t_conv = time(9, || to_detail_form(&photos[0], w, h, &mut forms[0]));
    for (p, f) in photos.iter().zip(forms.iter_mut()) {
        to_detail_form(p, w, h, f);
    }
    let refs: Vec<&DetailPhoto> = forms.iter().collect();
    let mut got = Vec::new();
    let t_detail = time(9, || relight_encode_420(&refs, coefs, &enc, &mut got));
    let t_relight = time(9, || {
        relight_planar_f16(&inputs, coefs, plane, full.data_mut()).expect("relight")
    });
    let t_encode = time(9, || {
        to_ycbcr_planes(&enc, &full, Y4mChroma::C420Jpeg, &mut want)
    });
    println!(
        "  4:2:0 full path split: relight RGB {:.2} ms, encode {:.2} ms",
        t_relight * 1e3,
        t_encode * 1e3
    );
    let full_bytes = (n * plane * 6 + plane * 12 * 2) as f64;
    let detail = detail_bytes(&refs) as f64;
    // Error of the detail form's 8-bit planes against the full path's.
    let psnr = |a: &[u8], b: &[u8]| {
        let mse = a
            .iter()
            .zip(b)
            .map(|(x, y)| (f64::from(*x) - f64::from(*y)).powi(2))
            .sum::<f64>()
            / a.len() as f64;
        10.0 * (255.0f64 * 255.0 / mse.max(1e-12)).log10()
    };
    let max = got
        .iter()
        .zip(&want)
        .map(|(a, b)| a.abs_diff(*b))
        .max()
        .unwrap_or(0);
    println!(
        "  4:2:0 output, full path (relight RGB + encode): {:.2} ms/frame ({:.0} fps), moves {:.0} MB, bound {:.2} ms",
        t_full * 1e3, 1.0 / t_full, full_bytes / 1e6, full_bytes / bw * 1e3
    );
    println!(
        "  4:2:0 output, detail form fused (relight luma + block means + encode): {:.2} ms/frame ({:.0} fps), reads {:.0} MB, bound {:.2} ms; + {:.2} ms per arriving frame to convert; \
         error vs full path: Y' PSNR {:.1} dB, Cb/Cr PSNR {:.1} dB, max {} codes",
        t_detail * 1e3, 1.0 / t_detail, detail / 1e6, detail / bw * 1e3, t_conv * 1e3,
        psnr(&got[..plane], &want[..plane]), psnr(&got[plane..], &want[plane..]), max
    );
}

fn main() {
    let (w, h, n) = (1920usize, 1080usize, 20usize);
    let samples = w * h * 3;
    let reps = 15;
    let (photos32, coefs) = relume::relight::synthetic_basis(w, h, n);
    // `RELUME_BENCH_ONLY=420`: only the 4:2:0 comparison, on all threads.
    if std::env::var("RELUME_BENCH_ONLY").as_deref() == Ok("420") {
        let bw = triad(reps);
        println!("triad: {:.2} GB/s (median of {reps})", bw / 1e9);
        four_two_zero(w, h, n, &coefs, bw);
        return;
    }
    let photos16 = photos32.to_f16().expect("in range");
    let u16s: Vec<Vec<u16>> = (0..n)
        .map(|k| {
            (0..samples)
                .map(|i| ((i * 7 + k * 13) % 1000) as u16 * 60)
                .collect()
        })
        .collect();
    let u16_refs: Vec<&[u16]> = u16s.iter().map(Vec::as_slice).collect();
    let so = vec![(1.0f32 / 60000.0, 0.0f32); n];
    let planar: Vec<Vec<f16>> = photos16
        .photos
        .iter()
        .map(|p| match p {
            relume::relight::PhotoData::F16(v) => v.clone(),
            relume::relight::PhotoData::F32(_) => unreachable!(),
        })
        .collect();
    let planar_refs: Vec<&[f16]> = planar.iter().map(Vec::as_slice).collect();
    let mut out = vec![0.0f32; samples];
    println!(
        "machine: {} threads, {}, SIMD kernel: {}; 1920x1080, N = {n}",
        rayon::current_num_threads(),
        std::env::consts::ARCH,
        relume::relight::kernel::simd_available()
    );
    let all = rayon::current_num_threads();
    for threads in [1, all] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("pool");
        pool.install(|| {
            let bw = triad(reps);
            println!(
                "[{threads} thread(s)] triad: {:.2} GB/s (median of {reps})",
                bw / 1e9
            );
            let out_bytes = samples * 4;
            let mut cases: Vec<(&str, usize, f64)> = Vec::new();
            let t = time(reps, || relight(&photos32, &coefs, &mut out).expect("relight"));
            cases.push(("f32", photos32.bytes(), t));
            let t = time(reps, || relight_photo_at_a_time(&photos32, &coefs, &mut out));
            cases.push(("f32, previous kernel (baseline)", photos32.bytes(), t));
            let t = time(reps, || relight(&photos16, &coefs, &mut out).expect("relight"));
            cases.push(("f16", photos16.bytes(), t));
            let t = time(reps, || relight_photo_at_a_time(&photos16, &coefs, &mut out));
            cases.push(("f16, previous kernel (baseline)", photos16.bytes(), t));
            let t = time(reps, || {
                relight_u16(&u16_refs, &so, &coefs, &mut out).expect("relight")
            });
            cases.push(("u16", n * samples * 2, t));
            let t = time(reps, || {
                relight_planar_f16(&planar_refs, &coefs, w * h, &mut out).expect("relight")
            });
            cases.push(("f16 planar (pipeline)", n * samples * 2, t));
            if let Some(t) = numpy_peer(threads) {
                cases.push(("numpy tensordot f32 (peer)", photos32.bytes(), t));
            }
            for (name, in_bytes, t) in cases {
                let bytes = (in_bytes + out_bytes) as f64;
                println!(
                    "  relight {name}: {:.2} ms/frame; moves {:.0} MB, bound at the triad {:.2} ms; {:.2} GB/s = {:.2} of triad",
                    t * 1e3,
                    bytes / 1e6,
                    bytes / bw * 1e3,
                    bytes / t / 1e9,
                    bytes / t / bw,
                );
            }
            if threads == all {
                four_two_zero(w, h, n, &coefs, bw);
            }
        });
    }
}

/// The numpy peer (`np.tensordot(w, imgs, 1)` over N f32 photographs), median of 7,
/// on `threads` BLAS threads; `None` when python3 with numpy is not installed.
fn numpy_peer(threads: usize) -> Option<f64> {
    let script = "import numpy as np, time\n\
imgs = (np.arange(20*1080*1920*3, dtype=np.float32) % 1000 / 1000).reshape(20, 1080, 1920, 3)\n\
w = np.linspace(0.1, 1, 20).astype(np.float32)\n\
np.tensordot(w, imgs, 1)\n\
ts = []\n\
for _ in range(7):\n    t = time.perf_counter(); np.tensordot(w, imgs, 1); ts.append(time.perf_counter() - t)\n\
print(sorted(ts)[3])\n";
    let t = threads.to_string();
    let out = std::process::Command::new("python3")
        .arg("-c")
        .arg(script)
        .env("OMP_NUM_THREADS", &t)
        .env("OPENBLAS_NUM_THREADS", &t)
        .env("MKL_NUM_THREADS", &t)
        .output()
        .ok()?;
    if !out.status.success() {
        return None;
    }
    String::from_utf8(out.stdout).ok()?.trim().parse().ok()
}
