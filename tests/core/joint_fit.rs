//! The fallible exact solver (a non-finite problem is an error, not a panic), the joint fit's
//! algebra (in-span lighting is reproduced exactly, its coefficients round-trip through the relight
//! plan so edits keep acting per light), the camera sensor's statistics, labelled panels.

use nalgebra::{DMatrix, DVector};
use relume::fit::{solve_exact, try_solve_exact, FitError, Quadratic};
use relume::fit_joint::{plan_inputs, Estimate, StageFit};
use relume::relight::{Condition, RelightPlan};
use relume::sh::StagePattern;
use relume::sim::image::Image;
use relume::sim::render::SensorNoise;

#[test]
fn try_solve_exact_rejects_non_finite_problems_and_agrees_otherwise() {
    let good = Quadratic {
        g: DMatrix::from_row_slice(2, 2, &[2.0, 0.5, 0.5, 1.0]),
        b: DVector::from_vec(vec![1.0, 0.3]),
        yy: 1.0,
    };
    let a = try_solve_exact(&good, 0.0, 4.0).unwrap();
    assert_eq!(a.x, solve_exact(&good, 0.0, 4.0).x);
    for bad in [f64::NAN, f64::INFINITY] {
        let mut q = good.clone();
        q.g[(0, 1)] = bad;
        q.b[1] = bad;
        assert_eq!(
            try_solve_exact(&q, 0.0, 4.0).unwrap_err(),
            FitError::NonFinite { entries: 2 }
        );
    }
}

/// A small stage: `l` directions on the sphere, `n` random non-negative patterns.
fn setup(l: usize, n: usize) -> (Vec<glam::DVec3>, Vec<Vec<f64>>) {
    let dirs = relume::lights::sphere_layout(l);
    let mut s = 12345u64;
    let mut rnd = || {
        s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (s >> 11) as f64 / (1u64 << 53) as f64
    };
    let pats = (0..n).map(|_| (0..l).map(|_| rnd()).collect()).collect();
    (dirs, pats)
}

#[test]
fn joint_fit_reproduces_lighting_inside_the_patterns_span() {
    // If E = P a exactly, the optimum under any positive-definite prior is c = a (the error
    // ‖E − Pc‖_M̂ is zero there); the map is (PᵀM̂P)⁻¹PᵀM̂, so c = a up to rounding.
    let (dirs, pats) = setup(60, 8);
    // A Gram from a made-up subject: T = random non-negative transport of 40 pixels.
    let t = DMatrix::from_fn(40, 60, |i, j| ((i * 7 + j * 13) % 11) as f64 / 11.0);
    let p = DMatrix::from_fn(60, 8, |j, k| pats[k][j]);
    let tp = &t * &p;
    let g = tp.transpose() * &tp;
    let fit = StageFit::new(
        &dirs,
        &pats,
        &[g.clone(), g.clone(), g],
        Estimate::ModelOnly,
    );
    let a = [0.7, -0.2, 1.5, 0.0, 0.3, 2.0, -1.0, 0.4];
    let e: Vec<[f64; 3]> = (0..60)
        .map(|j| {
            let v: f64 = (0..8).map(|k| pats[k][j] * a[k]).sum();
            [v, 2.0 * v, 0.5 * v]
        })
        .collect();
    let c = fit.coefficients(&e);
    for k in 0..8 {
        for (ch, s) in [1.0, 2.0, 0.5].iter().enumerate() {
            assert!(
                (c[k][ch] - a[k] * s).abs() < 1e-6 * (1.0 + a[k].abs()),
                "photo {k} channel {ch}: {} vs {}",
                c[k][ch],
                a[k] * s
            );
        }
    }
}

#[test]
fn joint_coefficients_round_trip_through_the_relight_plan() {
    // SH 0..4 (uniform first, offsets on the others) and two lights: plan_inputs inverts
    // RelightPlan::coefficients with every weight 1, so a light's energy is the handle edits scale.
    let plan = RelightPlan {
        conditions: vec![
            Condition::Sh(0),
            Condition::Sh(1),
            Condition::Sh(2),
            Condition::Sh(3),
            Condition::Local(0),
            Condition::Local(1),
        ],
        sh_patterns: vec![
            StagePattern {
                scale: 3.5,
                offset: 0.0,
            },
            StagePattern {
                scale: 2.0,
                offset: -1.0,
            },
            StagePattern {
                scale: 1.5,
                offset: -0.7,
            },
            StagePattern {
                scale: 2.5,
                offset: -1.2,
            },
        ],
        light_power: vec![0.3, 0.05],
    };
    let coefs: Vec<[f64; 3]> = (0..6)
        .map(|j| [j as f64 - 2.0, 0.5 * j as f64, 1.0 / (1.0 + j as f64)])
        .collect();
    let (sh, e) = plan_inputs(&plan, &coefs, 4, 2);
    let back = plan.coefficients(&sh, &e, &[1.0; 3], true);
    for (a, b) in coefs.iter().zip(&back) {
        for ch in 0..3 {
            // f32 output of the plan: relative 1e-6.
            assert!((a[ch] - f64::from(b[ch])).abs() < 1e-5, "{a:?} vs {b:?}");
        }
    }
}

#[test]
fn sensor_noise_has_the_stated_statistics() {
    let s = SensorNoise::default();
    // A flat image at 0.5 with an all-on frame peaking at 1.0: gain 8000 e- per unit, so 4000 e-.
    let all_on = Image {
        width: 1,
        height: 1,
        data: vec![[1.0; 3]],
    };
    let gain = s.gain(&all_on);
    assert!((gain - 8000.0).abs() < 1e-9);
    let img = Image {
        width: 256,
        height: 256,
        data: vec![[0.5; 3]; 256 * 256],
    };
    let noisy = s.apply(&img, gain, 3);
    let v: Vec<f64> = noisy
        .data
        .iter()
        .flatten()
        .map(|x| f64::from(*x) * gain)
        .collect();
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
    // Expected: mean 4000 e-, variance 4000 (shot) + 100 (read) + step²/12 (ADC, 2.44 e- step).
    let step: f64 = 10_000.0 / 4096.0;
    let want = 4000.0 + 100.0 + step * step / 12.0;
    // 196 608 samples: the mean's standard error is 0.15 e-, the variance's 0.32% (normal).
    assert!((mean - 4000.0).abs() < 1.0, "mean {mean}");
    assert!(
        (var / want - 1.0).abs() < 0.02,
        "variance {var} want {want}"
    );
    // Quantised to the ADC step, saturated at the full well.
    assert!(v
        .iter()
        .all(|x| ((x / step) - (x / step).round()).abs() < 1e-3));
    let bright = s.apply(
        &Image {
            width: 1,
            height: 1,
            data: vec![[5.0; 3]],
        },
        gain,
        0,
    );
    assert!(f64::from(bright.data[0][0]) * gain <= 10_000.0 + 1e-6);
    // Deterministic per key.
    assert_eq!(s.apply(&img, gain, 3).data, noisy.data);
}

#[test]
fn labelled_panels_keep_their_size_and_draw_white_text() {
    let img = Image {
        width: 64,
        height: 40,
        data: vec![[0.1; 3]; 64 * 40],
    };
    let l = relume::sim::label::labelled(&img, "SH ONLY", 0.5);
    assert_eq!((l.width, l.height), (64, 40));
    // White at exposure 0.5 is 2.0; the 'S' of "SH" starts at (1, 1) and its top row is lit.
    assert!(l.data.iter().any(|p| p[0] == 2.0));
    assert_eq!(l.data[39 * 64], [0.1; 3], "below the strip nothing changes");
}

#[test]
fn cell_index_integrates_like_the_stage() {
    // The same nearest-LED sum as Stage::integrate_env, precomputed as runs of pixels. Each run is
    // summed in f32: n terms in f32 carry a relative error of at most n·2⁻²⁴ of their (non-negative)
    // sum, and a run is at most one row long, so the bound per cell is width·2⁻²⁴ of its power
    // (plus f64 summation order, 1e-12 of the total).
    let stage = relume::stage::load_stage("ls253").unwrap();
    for w in [64usize, 512] {
        let em = relume::method::procedural_em(w);
        let a = relume::fit_joint::CellIndex::new(&stage, w, w / 2).integrate(&em);
        let b = stage.integrate_env(&em);
        let total: f64 = b.iter().map(|v| v[0]).sum();
        let rel = w as f64 * 2f64.powi(-24);
        for (x, y) in a.iter().zip(&b) {
            for k in 0..3 {
                assert!(
                    (x[k] - y[k]).abs() <= rel * y[k].abs() + 1e-12 * total.max(1.0),
                    "{w}: {} vs {}",
                    x[k],
                    y[k]
                );
            }
        }
    }
}

/// SH band energies `Σ_m Σ_rgb c_lm²` for l = 0..=3.
fn band_energies(c: &[[f64; 3]]) -> [f64; 4] {
    let mut e = [0.0; 4];
    for (k, v) in c.iter().enumerate() {
        let l = (k as f64).sqrt() as usize;
        e[l] += v.iter().map(|x| x * x).sum::<f64>();
    }
    e
}

#[test]
fn sh_projection_at_source_resolution_matches_an_exact_quadrature() {
    // Exact quadrature of the piecewise-constant map: each pixel's radiance times ∫ Y_lm over the
    // pixel's area, the integral by a 4×4 midpoint rule in (θ, φ) with weight sin θ (the SH of
    // order ≤ 3 are smooth at the 0.35° pixel scale: the rule's error is ~1e-7 relative). Goal:
    // `relume eval`'s source-resolution projection within 0.1% per band.
    use relume::sh::{eval_basis, project};
    use std::f64::consts::PI;
    let p = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/envmaps/valid/city.exr");
    let em = relume::cli::simulate::load_env(&p).unwrap();
    let (w, h) = (em.width(), em.height());
    let order = 3;
    let ours = band_energies(&project(&em, order));
    let s = 4;
    let mut exact = vec![[0.0f64; 3]; 16];
    let mut y = [0.0f64; 16];
    let (dt, dp) = (PI / (h * s) as f64, 2.0 * PI / (w * s) as f64);
    for r in 0..h {
        // ∫ Y over each sub-cell of this row, per column position within a pixel.
        for c in 0..w {
            let px = em.get(r, c);
            for i in 0..s {
                let theta = (r * s + i) as f64 * dt + 0.5 * dt;
                let wgt = theta.sin() * dt * dp;
                for j in 0..s {
                    let phi = (c * s + j) as f64 * dp + 0.5 * dp;
                    eval_basis(order, relume::envmap::angles_to_dir(theta, phi), &mut y);
                    for k in 0..16 {
                        for ch in 0..3 {
                            exact[k][ch] += f64::from(px[ch]) * y[k] * wgt;
                        }
                    }
                }
            }
        }
    }
    let ex = band_energies(&exact);
    let work = band_energies(&project(&em.downsample(64, 32), order));
    for l in 0..4 {
        let rel = (ours[l] / ex[l] - 1.0).abs();
        println!(
            "band {l}: source {:.3e} (rel {rel:.2e}), 64x32 rel {:.2e}",
            ours[l],
            (work[l] / ex[l] - 1.0).abs()
        );
        assert!(rel < 1e-3, "band {l}: {} vs exact {}", ours[l], ex[l]);
    }
}
