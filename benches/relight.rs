//! Benchmark: the relight kernel at 1920x1080, N = 20, against a STREAM-like triad measured in the
//! same run (bytes moved per second), for f32 and f16 basis photographs. Prints medians and ratios.
//! Run: `cargo bench --bench relight`.

use rayon::prelude::*;
use relume::relight::relight;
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

fn main() {
    let (w, h, n) = (1920usize, 1080usize, 20usize);
    let samples = w * h * 3;
    let reps = 15;
    // STREAM-like triad a = b + s*c over arrays far larger than the caches (3 x 128 MiB).
    let len = 32 << 20;
    let b: Vec<f32> = (0..len).map(|i| (i % 97) as f32).collect();
    let c: Vec<f32> = (0..len).map(|i| (i % 89) as f32).collect();
    let mut a = vec![0.0f32; len];
    let chunk = 1 << 16;
    let t_triad = time(reps, || {
        a.par_chunks_mut(chunk)
            .zip(b.par_chunks(chunk))
            .zip(c.par_chunks(chunk))
            .for_each(|((a, b), c)| {
                for i in 0..a.len() {
                    a[i] = b[i] + 1.5 * c[i];
                }
            })
    });
    let triad_bw = (3 * len * 4) as f64 / t_triad;
    let (photos32, coefs) = relume::relight::synthetic_basis(w, h, n);
    let photos16 = photos32.to_f16().expect("in range");
    let mut out = vec![0.0f32; samples];
    println!(
        "machine: {} threads (rayon), {}",
        rayon::current_num_threads(),
        std::env::consts::ARCH
    );
    println!("triad: {:.2} GB/s (median of {reps})", triad_bw / 1e9);
    let mut t32 = 0.0;
    for (name, p) in [("f32", &photos32), ("f16", &photos16)] {
        let t = time(reps, || relight(p, &coefs, &mut out).expect("relight"));
        let bytes = (p.bytes() + samples * 4) as f64;
        if name == "f32" {
            t32 = t;
        }
        println!(
            "relight {name}: {:.2} ms/frame, {:.2} GB/s = {:.2} of triad; frame time {:.2} of the f32 path",
            t * 1e3,
            bytes / t / 1e9,
            bytes / t / triad_bw,
            t / t32
        );
    }
}
