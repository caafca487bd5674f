//! Local-light energies, the exact and Nelder–Mead fits, and the relight kernel.

use glam::DVec3;
use relume::envmap::EnvMap;
use relume::factor::{Basis, BasisConfig, Space};
use relume::fit::{
    self, kkt_violation, nelder_mead, solve_exact, NmSettings, OriginalObjective, PcaObjective,
    Solver,
};
use relume::lights::{default_lights, sphere_layout, LocalLight};
use relume::method::{procedural_em, FitSettings, Fitter};
use relume::relight::{relight, relight_reference, BasisPhotos, PhotoData};

#[test]
fn gaussian_lobe_integral_matches_closed_form_1_to_60_degrees() {
    // Equal-weight quadrature on 2M Fibonacci points (spacing ~0.14 degrees).
    let n = 2_000_000;
    let pts = sphere_layout(n);
    let w = 4.0 * std::f64::consts::PI / n as f64;
    for width in [1.0, 2.0, 5.0, 10.0, 20.0, 40.0, 60.0] {
        let l = LocalLight::gaussian(DVec3::new(0.3, 0.8, -0.2), width);
        let q: f64 = pts.iter().map(|d| l.eval(*d)).sum::<f64>() * w;
        let cf = l.integral();
        assert!(
            (q - cf).abs() / cf < 2e-3,
            "width {width}: quadrature {q} closed form {cf}"
        );
    }
}

#[test]
fn light_energy_is_exact_when_the_lobe_is_narrower_than_a_pixel() {
    // A 64x32 working grid has 5.6-degree pixels; lobes of 0.05..60 degrees.
    let (w, h) = (64, 32);
    let em = {
        let mut m = EnvMap::black(w, h);
        m.pixels_mut()[5 * w + 20] = [100.0, 50.0, 25.0];
        m
    };
    let hot_dir = em.dir(5, 20);
    let power = em.integral();
    for width in [0.05, 0.5, 2.0, 10.0, 60.0] {
        let lights = vec![LocalLight::gaussian(
            hot_dir + DVec3::new(0.01, 0.0, 0.0),
            width,
        )];
        let basis = Basis::new(
            BasisConfig {
                sh_order: None,
                lights,
            },
            w,
            h,
        );
        let f = basis.factorize(&em);
        for ch in 0..3 {
            assert!(
                (f.energies[0][ch] - power[ch]).abs() < 1e-9 * power[ch],
                "width {width}: {:?} vs {power:?}",
                f.energies[0]
            );
        }
        // The discretised light (weight 1) carries exactly that power.
        let approx = basis.approximation(&f, &[1.0]);
        let p = approx.integral();
        assert!(
            (p[0] - power[0]).abs() < 1e-4 * power[0],
            "width {width}: {p:?}"
        );
        assert!(approx
            .pixels()
            .iter()
            .all(|c| c.iter().all(|v| v.is_finite() && *v >= 0.0)));
    }
}

#[test]
fn residual_split_conserves_power() {
    let em = procedural_em(256);
    let basis = Basis::new(
        BasisConfig {
            sh_order: Some(2),
            lights: default_lights(11, 12.0),
        },
        64,
        32,
    );
    let f = basis.factorize(&em);
    // Σ c_i equals the clamped residual's power.
    let work = em.downsample(64, 32);
    let mut res = 0.0;
    for (p, px) in work.pixels().iter().enumerate() {
        res += (px[0] as f64 - f.recon[p][0]).max(0.0) * basis.omega[p];
    }
    let sum: f64 = f.energies.iter().map(|e| e[0]).sum();
    assert!((sum - res).abs() < 1e-9 * res, "{sum} vs {res}");
}

fn problems() -> Vec<relume::factor::LsProblem> {
    let mut v = Vec::new();
    for (i, w) in [64usize, 128].iter().enumerate() {
        let em = procedural_em(256 + 128 * i);
        let basis = Basis::new(
            BasisConfig {
                sh_order: Some(2),
                lights: default_lights(11, 8.0 + 6.0 * i as f64),
            },
            *w,
            w / 2,
        );
        let f = basis.factorize(&em);
        for s in Space::ALL {
            v.push(basis.problem(&f, s));
        }
    }
    v
}

#[test]
fn exact_solver_satisfies_kkt_and_beats_nelder_mead_and_unoptimized() {
    for p in problems() {
        let q = p.normal();
        let k = p.a.ncols();
        for w_max in [1.0, 4.0, 100.0] {
            let r = solve_exact(&q, 0.0, w_max);
            assert!(r
                .x
                .iter()
                .all(|v| v.is_finite() && (0.0..=w_max).contains(v)));
            let kkt = kkt_violation(&q, &r.x, 0.0, w_max);
            assert!(kkt < 1e-8, "KKT violation {kkt} (w_max {w_max})");
            let opt = p.relative_error(&r.x);
            assert!(opt <= p.relative_error(&vec![1.0f64.min(w_max); k]) + 1e-12);
            for obj in [
                &PcaObjective::new(&p) as &dyn fit::Objective,
                &OriginalObjective::new(&p),
            ] {
                let nm = nelder_mead(
                    obj,
                    k,
                    0.0,
                    w_max,
                    NmSettings {
                        max_iter: 300,
                        ..Default::default()
                    },
                );
                assert!(
                    nm.x.iter().all(|v| (0.0..=w_max).contains(v)),
                    "NM left its bounds: {:?}",
                    nm.x
                );
                assert!(
                    p.relative_error(&nm.x) >= opt - 1e-9,
                    "NM {} below the exact optimum {opt}",
                    p.relative_error(&nm.x)
                );
                for pair in nm.history.windows(2) {
                    assert!(pair[1] <= pair[0], "NM best value rose");
                }
            }
        }
    }
}

#[test]
fn rank_deficient_basis_gives_finite_bounded_weights_and_reports_rank() {
    let d = DVec3::new(0.2, 0.9, 0.1);
    let lights = vec![
        LocalLight::gaussian(d, 10.0),
        LocalLight::gaussian(d, 10.0),
        LocalLight::gaussian(DVec3::Y, 10.0),
    ];
    let basis = Basis::new(
        BasisConfig {
            sh_order: Some(1),
            lights,
        },
        64,
        32,
    );
    let f = basis.factorize(&procedural_em(128));
    for s in Space::ALL {
        let p = basis.problem(&f, s);
        for solver in [Solver::Exact, Solver::NelderMead, Solver::NelderMeadEm] {
            let r = fit::fit(&p, solver, 4.0, NmSettings::default());
            assert!(
                r.x.iter().all(|v| v.is_finite() && (0.0..=4.0).contains(v)),
                "{solver:?} {:?}",
                r.x
            );
            assert_eq!(r.effective_rank, 3, "{solver:?} in {s:?}");
        }
    }
}

#[test]
fn all_zero_em_fits_to_finite_weights() {
    let f = Fitter::new(FitSettings::default());
    let r = f.report(&EnvMap::black(64, 32));
    assert!(r.weights.iter().all(|v| v.is_finite()));
    assert!(r.rms.fitted.em.is_finite() && r.rms.fitted.diffuse.is_finite());
}

#[test]
fn relight_kernel_matches_f64_reference_in_f32_and_f16() {
    let (w, h) = (97, 61); // not a multiple of the chunk size
    let n = 20;
    let photos: Vec<PhotoData> = (0..n)
        .map(|k| {
            PhotoData::F32(
                (0..w * h * 3)
                    .map(|i| ((i * 31 + k * 17) % 1000) as f32 / 250.0)
                    .collect(),
            )
        })
        .collect();
    let b = BasisPhotos {
        width: w,
        height: h,
        photos,
    };
    let coefs: Vec<[f32; 3]> = (0..n)
        .map(|k| [0.1 * k as f32, 1.0 - 0.03 * k as f32, 0.5])
        .collect();
    for basis in [b.clone(), b.to_f16().unwrap()] {
        let mut out = vec![0.0f32; w * h * 3];
        relight(&basis, &coefs, &mut out).unwrap();
        let r = relight_reference(&basis, &coefs);
        for (a, e) in out.iter().zip(&r) {
            assert!(
                (*a as f64 - e).abs() <= 1e-5 * e.abs().max(1.0),
                "{a} vs {e}"
            );
        }
    }
    // Linear in the weights.
    let mut o1 = vec![0.0f32; w * h * 3];
    let mut o2 = vec![0.0f32; w * h * 3];
    relight(&b, &coefs, &mut o1).unwrap();
    let c2: Vec<[f32; 3]> = coefs
        .iter()
        .map(|c| [2.0 * c[0], 2.0 * c[1], 2.0 * c[2]])
        .collect();
    relight(&b, &c2, &mut o2).unwrap();
    for (a, c) in o1.iter().zip(&o2) {
        assert!((2.0 * a - c).abs() <= 1e-5 * c.abs().max(1.0));
    }
}

#[test]
fn f16_conversion_rejects_values_above_65504() {
    let b = BasisPhotos {
        width: 1,
        height: 1,
        photos: vec![PhotoData::F32(vec![1.0, 70000.0, 0.0])],
    };
    let e = b.to_f16().unwrap_err().to_string();
    assert!(e.contains("70000") && e.contains("f32"), "{e}");
}

#[test]
fn f16_simd_path_matches_portable_path() {
    use half::f16;
    let n = 24 * 50 + 7; // exercises the tail
    let x: Vec<f16> = (0..n)
        .map(|i| f16::from_f32(((i * 37) % 501) as f32 / 7.0 - 20.0))
        .collect();
    let c = [0.3f32, -1.25, 2.0];
    let mut a: Vec<f32> = (0..n).map(|i| i as f32 * 0.01).collect();
    let mut b = a.clone();
    let mut scratch = vec![0.0f32; n];
    relume::relight::accumulate_f16_dispatch(&mut a, &x, &c);
    relume::relight::accumulate_f16_portable(&mut b, &x, &c, &mut scratch);
    for (p, q) in a.iter().zip(&b) {
        // FMA rounds once, the portable path twice.
        assert!((p - q).abs() <= 1e-6 * q.abs().max(1.0), "{p} vs {q}");
    }
}
