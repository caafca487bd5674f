//! Benchmark: factorise + fit of a 1024x512 EM at N = 20 (9 SH + 11 local lights), from the decoded
//! image to the weights, at the default working resolution; and the solvers on their own.

use criterion::{criterion_group, criterion_main, Criterion};
use relume::factor::Space;
use relume::fit::{self, NmSettings, Solver};
use relume::method::{procedural_em, FitSettings, Fitter};
use std::hint::black_box;

fn load_or_procedural() -> relume::envmap::EnvMap {
    let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/envmaps/valid/city.exr");
    relume::envmap::io::load(&p, &Default::default()).map(|(m, _)| m).unwrap_or_else(|_| procedural_em(1024))
}

fn bench(c: &mut Criterion) {
    let em = load_or_procedural();
    let fitter = Fitter::new(FitSettings::default());
    c.bench_function("factorise+fit 1024x512 N=20 (exact, default objective)", |b| b.iter(|| black_box(fitter.fit_only(black_box(&em)))));
    let f = fitter.basis.factorize(&em);
    c.bench_function("factorise only (downsample+project+residual)", |b| b.iter(|| black_box(fitter.basis.factorize(black_box(&em)))));
    let work = em.downsample(fitter.basis.width, fitter.basis.height);
    c.bench_function("downsample 1024x512 -> working", |b| b.iter(|| black_box(em.downsample(fitter.basis.width, fitter.basis.height))));
    let _ = work;
    for space in Space::ALL {
        let p = fitter.basis.problem(&f, space);
        c.bench_function(&format!("problem build ({})", space.name()), |b| b.iter(|| black_box(fitter.basis.problem(&f, space))));
        for solver in [Solver::Exact, Solver::NelderMead, Solver::NelderMeadEm] {
            c.bench_function(&format!("solve {} in {} space (600 it cap)", solver.name(), space.name()), |b| b.iter(|| black_box(fit::fit(&p, solver, 4.0, NmSettings::default()))));
        }
    }
}

criterion_group! { name = benches; config = Criterion::default().sample_size(20).warm_up_time(std::time::Duration::from_millis(300)).measurement_time(std::time::Duration::from_secs(1)); targets = bench }
criterion_main!(benches);
