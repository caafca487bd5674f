//! Criterion benchmarks of the core kernels, short measurement times: SH projection of a working EM,
//! the residual split (factorisation with known SH), a full factorisation, the exact weight fit, and
//! the relight kernel (f32 and f16, 640×480, N = 20). Run: `cargo bench --bench kernels`.

use criterion::{criterion_group, criterion_main, Criterion};
use relume::factor::{Basis, Space};
use relume::fit::{fit, NmSettings, Solver};
use relume::method::{procedural_em, FitSettings, DEFAULT_W_MAX};
use relume::relight::relight;
use relume::sh::ShGrid;
use std::hint::black_box;
use std::time::Duration;

fn bench(c: &mut Criterion) {
    let (w, h) = (64usize, 32usize);
    let em = procedural_em(512);
    let work = em.downsample(w, h);
    let basis = Basis::new(FitSettings::default().basis_config(), w, h);
    let mut g = c.benchmark_group("kernels");
    g.warm_up_time(Duration::from_millis(300))
        .measurement_time(Duration::from_secs(1))
        .sample_size(20);

    let grid = ShGrid::new(w, h, 2);
    g.bench_function("sh_project_64x32_order2", |b| {
        b.iter(|| black_box(grid.project(black_box(&work))))
    });
    let sh = grid.project(&work);
    g.bench_function("residual_9+11_64x32", |b| {
        b.iter(|| black_box(basis.factorize_with_sh(black_box(&work), sh.clone())))
    });
    g.bench_function("factorize_9+11_from_512x256", |b| {
        b.iter(|| black_box(basis.factorize(black_box(&em))))
    });
    let f = basis.factorize(&work);
    let p = basis.problem(&f, Space::Glossy);
    g.bench_function("fit_exact_9+11_glossy", |b| {
        b.iter(|| {
            black_box(fit(
                black_box(&p),
                Solver::Exact,
                DEFAULT_W_MAX,
                NmSettings::default(),
            ))
        })
    });

    let (pw, ph, n) = (640usize, 480usize, 20usize);
    let samples = pw * ph * 3;
    let (photos, coefs) = relume::relight::synthetic_basis(pw, ph, n);
    let p16 = photos.to_f16().expect("in range");
    let mut out = vec![0.0f32; samples];
    g.bench_function("relight_f32_640x480_n20", |b| {
        b.iter(|| relight(black_box(&photos), &coefs, &mut out).expect("relight"))
    });
    g.bench_function("relight_f16_640x480_n20", |b| {
        b.iter(|| relight(black_box(&p16), &coefs, &mut out).expect("relight"))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
