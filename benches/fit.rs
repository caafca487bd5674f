//! Benchmark: factorise + fit of a 1024x512 EM at N = 20 (9 SH + 11 local lights), from the decoded
//! image to the weights, at the default working resolution; the solvers on their own; and the
//! joint fit: its per-EM cost (downsample, cells, coefficients, plan inputs) and its
//! once-per-capture calibration.

use criterion::{criterion_group, criterion_main, Criterion};
use relume::factor::Space;
use relume::fit::{self, NmSettings, Solver};
use relume::method::{procedural_em, FitSettings, Fitter};
use std::hint::black_box;

fn load_or_procedural() -> relume::envmap::EnvMap {
    let p =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/envmaps/valid/city.exr");
    relume::envmap::io::load(&p, &Default::default())
        .map(|(m, _)| m)
        .unwrap_or_else(|_| procedural_em(1024))
}

fn bench(c: &mut Criterion) {
    let em = load_or_procedural();
    let fitter = Fitter::new(FitSettings::default());
    c.bench_function(
        "factorise+fit 1024x512 N=20 (exact, default objective)",
        |b| b.iter(|| black_box(fitter.fit_only(black_box(&em)))),
    );
    let f = fitter.basis.factorize(&em);
    c.bench_function("factorise only (downsample+project+residual)", |b| {
        b.iter(|| black_box(fitter.basis.factorize(black_box(&em))))
    });
    let work = em.downsample(fitter.basis.width, fitter.basis.height);
    c.bench_function("downsample 1024x512 -> working", |b| {
        b.iter(|| black_box(em.downsample(fitter.basis.width, fitter.basis.height)))
    });
    let _ = work;
    for space in Space::ALL {
        let p = fitter.basis.problem(&f, space);
        c.bench_function(&format!("problem build ({})", space.name()), |b| {
            b.iter(|| black_box(fitter.basis.problem(&f, space)))
        });
        for solver in [Solver::Exact, Solver::NelderMead, Solver::NelderMeadEm] {
            c.bench_function(
                &format!(
                    "solve {} in {} space (600 it cap)",
                    solver.name(),
                    space.name()
                ),
                |b| b.iter(|| black_box(fit::fit(&p, solver, 4.0, NmSettings::default()))),
            );
        }
    }
}

fn bench_joint(c: &mut Criterion) {
    use relume::fit_joint::{plan_inputs, CellIndex, Estimate, StageFit};
    let em = load_or_procedural();
    let stage = relume::stage::load_stage("ls253").expect("built-in stage");
    let set = relume::stage::conditions::SetSpec::load("9+11")
        .expect("built-in set")
        .build(&stage);
    let patterns: Vec<Vec<f64>> = set
        .conditions
        .iter()
        .map(|c| {
            c.led_powers(&stage)
                .iter()
                .map(|v| f64::from(v[0]))
                .collect()
        })
        .collect();
    // A made-up subject's Gram: 4096 pixels of non-negative transport.
    let l = stage.len();
    let t = nalgebra::DMatrix::from_fn(4096, l, |i, j| ((i * 7 + j * 13) % 17) as f64 / 17.0);
    let p = nalgebra::DMatrix::from_fn(l, patterns.len(), |j, k| patterns[k][j]);
    let tp = &t * &p;
    let g = tp.transpose() * &tp;
    let gram = [g.clone(), g.clone(), g];
    c.bench_function(
        "joint fit calibration (once per capture, N=20, 253 LEDs)",
        |b| {
            b.iter(|| {
                black_box(StageFit::new(
                    &stage.dirs,
                    &patterns,
                    &gram,
                    Estimate::default(),
                ))
            })
        },
    );
    let sf = StageFit::new(&stage.dirs, &patterns, &gram, Estimate::default());
    let fitter = Fitter::new(FitSettings::default());
    let (w, h) = (fitter.basis.width, fitter.basis.height);
    let cells = CellIndex::new(&stage, w, h);
    let plan = relume::relight::RelightPlan {
        conditions: (0..9)
            .map(relume::relight::Condition::Sh)
            .chain((0..11).map(relume::relight::Condition::Local))
            .collect(),
        sh_patterns: (0..9)
            .map(|_| relume::sh::StagePattern {
                scale: 2.0,
                offset: -1.0,
            })
            .collect(),
        light_power: vec![0.1; 11],
    };
    c.bench_function(
        "joint fit per EM 1024x512 (downsample+cells+coefficients)",
        |b| {
            b.iter(|| {
                let work = black_box(&em).downsample(w, h);
                let e = cells.integrate(&work);
                let coefs = sf.coefficients(&e);
                black_box(plan_inputs(&plan, &coefs, 9, 11))
            })
        },
    );
    // The default in `relume eval` since the glossy-LED fix: the cells integrated at the EM's
    // source resolution (a precomputed cell index, one pass over the source pixels).
    let cells_src = CellIndex::new(&stage, em.width(), em.height());
    c.bench_function(
        "joint fit per EM, cells at source (cells+coefficients+plan inputs)",
        |b| {
            b.iter(|| {
                let e = cells_src.integrate(black_box(&em));
                let coefs = sf.coefficients(&e);
                black_box(plan_inputs(&plan, &coefs, 9, 11))
            })
        },
    );
    // The per-pixel lookup that the run-length index replaced, in the same run: one LED index
    // and one solid angle per source pixel.
    let (sw, shh) = (em.width(), em.height());
    let per_pixel: Vec<(u32, f64)> = (0..sw * shh)
        .map(|i| {
            let (r, col) = (i / sw, i % sw);
            let d = relume::envmap::pixel_dir(sw, shh, r, col);
            let led = if d.y < stage.y_min {
                u32::MAX
            } else {
                relume::stage::layout::nearest(&stage.dirs, d) as u32
            };
            (led, relume::envmap::pixel_solid_angle(sw, shh, r))
        })
        .collect();
    c.bench_function(
        "cells at source, per-pixel lookup (the replaced form)",
        |b| {
            b.iter(|| {
                let mut e = vec![[0.0f64; 3]; stage.len()];
                for (p, &(j, o)) in black_box(&em).pixels().iter().zip(&per_pixel) {
                    if j != u32::MAX {
                        for k in 0..3 {
                            e[j as usize][k] += f64::from(p[k]) * o;
                        }
                    }
                }
                black_box(e)
            })
        },
    );
    c.bench_function("cells at source, run-length index (CellIndex)", |b| {
        b.iter(|| black_box(cells_src.integrate(black_box(&em))))
    });
    let work = em.downsample(w, h);
    c.bench_function("joint fit per working EM (cells+coefficients)", |b| {
        b.iter(|| black_box(sf.coefficients(&cells.integrate(black_box(&work)))))
    });
}

criterion_group! { name = benches; config = Criterion::default().sample_size(20).warm_up_time(std::time::Duration::from_millis(300)).measurement_time(std::time::Duration::from_secs(1)); targets = bench, bench_joint }
criterion_main!(benches);
