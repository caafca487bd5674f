//! Numerical hard cases: each test is named for what it tries to break and checks that the
//! result is finite, bounded and what the docs say. The table in `tests/HARD_CASES.md` lists every
//! case, the test that covers it (here or in an older suite) and what happened before.
//!
//! Everything runs at small working resolutions so the whole file takes a few seconds.

use glam::{DMat3, DVec3};
use nalgebra::{DVector, UnitQuaternion};
use proptest::prelude::*;
use relume::envmap::EnvMap;
use relume::factor::{Basis, BasisConfig, Space};
use relume::fit::{self, nelder_mead, solve_exact, NmSettings, PcaObjective, Quadratic, Solver};
use relume::lights::{default_lights, LocalLight};
use relume::method::{procedural_em, FitSettings, Fitter};
use relume::relight::{relight, relight_reference, BasisPhotos, PhotoData, RelightError};
use relume::rotation::{euler_deg, slerp, to_mat3, RotationKey, RotationTrack};
use relume::sh::{self, ShRotation};
use relume::temporal::{smooth_sequence, weight_flicker, CausalFit, SmootherSettings};

const W_MAX: f64 = 4.0;

fn settings(sh_order: usize, n_lights: usize, solver: Solver, objective: Space) -> FitSettings {
    FitSettings {
        sh_order,
        n_lights,
        solver,
        objective,
        work_width: 32,
        nm: NmSettings {
            max_iter: 200,
            ..NmSettings::default()
        },
        ..FitSettings::default()
    }
}

/// Every number a fit report carries is finite and the weights lie in `[0, W_MAX]`.
fn assert_report_sane(ctx: &str, f: &Fitter, em: &EnvMap) {
    let r = f.report(em);
    assert!(
        r.weights
            .iter()
            .all(|v| v.is_finite() && (0.0..=W_MAX).contains(v)),
        "{ctx}: weights {:?}",
        r.weights
    );
    for e in [
        r.rms.fitted,
        r.rms.unoptimized,
        r.rms.sh_only,
        r.rms.local_only,
    ] {
        assert!(
            e.em.is_finite() && e.diffuse.is_finite() && e.glossy.is_finite(),
            "{ctx}: {e:?}"
        );
    }
    assert!(
        r.objective_value.is_finite() && r.objective_optimum.is_finite(),
        "{ctx}"
    );
    assert!(
        r.objective_value >= r.objective_optimum - 1e-9,
        "{ctx}: {} below the exact optimum {}",
        r.objective_value,
        r.objective_optimum
    );
    assert!(r.effective_rank <= f.basis.k(), "{ctx}");
    assert!(
        r.lights
            .iter()
            .all(|l| l.energy.iter().all(|v| v.is_finite() && *v >= 0.0)),
        "{ctx}: {:?}",
        r.lights
    );
    assert!(
        r.sh.iter().flatten().all(|v| v.is_finite()),
        "{ctx}: SH {:?}",
        r.sh
    );
}

fn sky_with_sun(w: usize, h: usize, sun: f32) -> EnvMap {
    let mut m = EnvMap::from_fn(w, h, |d| {
        let s = (0.01 + 0.02 * d.y.max(0.0)) as f32;
        [s, s, 1.2 * s]
    });
    let (r, c) = (h / 5, w / 3);
    m.pixels_mut()[r * w + c] = [sun, 0.9 * sun, 0.8 * sun];
    m
}

/// The degenerate EMs of `tests/HARD_CASES.md`, each with every solver and objective space.
#[test]
fn degenerate_ems_fit_to_finite_bounded_weights_with_every_solver() {
    let mut ems: Vec<(&str, EnvMap)> = vec![
        ("sun 1e6 over a dim sky", sky_with_sun(256, 128, 1e6)),
        ("sun 1e9 over a dim sky", sky_with_sun(256, 128, 1e9)),
        ("all zeros", EnvMap::black(64, 32)),
        (
            "constant",
            EnvMap::from_pixels(64, 32, vec![[0.7, 0.7, 0.7]; 64 * 32]),
        ),
        ("1x1", EnvMap::from_pixels(1, 1, vec![[2.0, 1.0, 0.5]])),
        (
            "4x2",
            EnvMap::from_pixels(
                4,
                2,
                (0..8).map(|i| [i as f32, 1.0, 8.0 - i as f32]).collect(),
            ),
        ),
        (
            "only below the horizon",
            EnvMap::from_fn(
                64,
                32,
                |d| if d.y < 0.0 { [3.0, 2.0, 1.0] } else { [0.0; 3] },
            ),
        ),
        (
            // In memory, bypassing the loader (which clamps them): the fit must still be finite.
            "negative pixels",
            EnvMap::from_fn(64, 32, |d| {
                let v = (d.x * 5.0) as f32;
                [v, -v.abs(), 0.1]
            }),
        ),
    ];
    let mut hot = EnvMap::black(64, 32);
    hot.pixels_mut()[7 * 64 + 40] = [5e4, 5e4, 5e4];
    ems.push(("single hot pixel", hot));
    for solver in [Solver::Exact, Solver::NelderMead, Solver::NelderMeadEm] {
        for space in Space::ALL {
            let f = Fitter::new(settings(2, 6, solver, space));
            for (name, em) in &ems {
                assert_report_sane(&format!("{name}, {solver:?}, {space:?}"), &f, em);
            }
        }
    }
}

/// A sun of 1e9 over a sky of 1e-2: the downsample and the factorisation accumulate in f64, so the
/// map's power survives to within f32 rounding, once the quadrature's own closed-form bias is known.
#[test]
fn sun_of_1e9_keeps_its_power_through_downsample_and_factorisation() {
    let em = sky_with_sun(512, 256, 1e9);
    let p0 = em.integral();
    let work = em.downsample(64, 32);
    let p1 = work.integral();
    // Closed form: a pixel's solid angle is taken at its centre, Δφ·Δθ·sin θ, against the exact
    // Δφ·2 sin θ sin(Δθ/2); their ratio (Δθ/2)/sin(Δθ/2) is the same for every row. The downsample
    // averages 8 × 8 source pixels by their solid angles, so the power of the 64×32 map is that of
    // the 512×256 map times the ratio of the two grids' biases, exactly but for rounding.
    let bias = |rows: f64| {
        let h = std::f64::consts::PI / rows / 2.0;
        h / h.sin()
    };
    let want = bias(32.0) / bias(256.0);
    for ch in 0..3 {
        // Rounding: each stored average is one f32 (relative 2^-24 = 6e-8); sums are f64.
        assert!(
            (p1[ch] / p0[ch] - want).abs() < 1e-6,
            "{ch}: {p0:?} vs {p1:?}, ratio {} vs {want}",
            p1[ch] / p0[ch]
        );
    }
    let basis = Basis::new(
        BasisConfig {
            sh_order: Some(2),
            lights: default_lights(11, 12.0),
        },
        64,
        32,
    );
    let f = basis.factorize(&em);
    // Σ c_i equals the clamped residual's power (the factor module's invariant) even at 1e9.
    let mut res = 0.0;
    for (p, px) in work.pixels().iter().enumerate() {
        res += (px[0] as f64 - f.recon[p][0]).max(0.0) * basis.omega[p];
    }
    let sum: f64 = f.energies.iter().map(|e| e[0]).sum();
    assert!((sum - res).abs() <= 1e-9 * res, "{sum} vs {res}");
    for s in Space::ALL {
        let p = basis.problem(&f, s);
        let r = solve_exact(&p.normal(), 0.0, W_MAX);
        assert!(r
            .x
            .iter()
            .all(|v| v.is_finite() && (0.0..=W_MAX).contains(v)));
        assert!(p.relative_error(&r.x).is_finite());
        assert!(
            fit::kkt_violation(&p.normal(), &r.x, 0.0, W_MAX) < 1e-6,
            "{s:?}"
        );
    }
}

/// 8192×4096 (33.5 M pixels, 400 MB as f32 RGB: allocated once, dropped at the end of the test):
/// downsampling only, power conserved, the sun lands in the right working pixel.
#[test]
fn em_8192x4096_downsamples_with_power_conserved() {
    let (w, h) = (8192, 4096);
    let mut data = vec![[0.05f32, 0.05, 0.06]; w * h];
    let (sr, sc) = (900, 5000);
    data[sr * w + sc] = [1e8, 1e8, 1e8];
    let em = EnvMap::from_pixels(w, h, data);
    let p0 = em.integral();
    let small = em.downsample(64, 32);
    drop(em);
    let p1 = small.integral();
    for ch in 0..3 {
        assert!(
            (p0[ch] - p1[ch]).abs() / p0[ch] < 2e-3,
            "{ch}: {p0:?} vs {p1:?}"
        );
    }
    let (r, c) = (sr * 32 / h, sc * 64 / w);
    let brightest = small
        .pixels()
        .iter()
        .enumerate()
        .max_by(|a, b| a.1[0].total_cmp(&b.1[0]))
        .unwrap()
        .0;
    assert_eq!(brightest, r * 64 + c);
    assert!(small
        .pixels()
        .iter()
        .flatten()
        .all(|v| v.is_finite() && *v > 0.0));
}

/// A constant EM is explained by the SH part alone: the residual, and so every light's energy, is
/// zero up to quadrature (measured: 2.4e-4 per light, 1.1e-4 of the map's power in all, the ripple
/// of the band-2 projection of a constant on a 64×32 centre-sampled grid). The fit must not divide
/// by it.
#[test]
fn lights_with_zero_residual_energy_fit_finite_and_bounded() {
    let em = EnvMap::from_pixels(64, 32, vec![[1.0, 1.0, 1.0]; 64 * 32]);
    let basis = Basis::new(
        BasisConfig {
            sh_order: Some(2),
            lights: default_lights(6, 12.0),
        },
        64,
        32,
    );
    let f = basis.factorize(&em);
    let power = em.integral()[0];
    for e in &f.energies {
        assert!(
            e.iter()
                .all(|v| v.is_finite() && *v >= 0.0 && *v < 1e-4 * power),
            "{e:?}"
        );
    }
    for s in Space::ALL {
        let p = basis.problem(&f, s);
        for solver in [Solver::Exact, Solver::NelderMead, Solver::NelderMeadEm] {
            let r = fit::fit(&p, solver, W_MAX, NmSettings::default());
            assert!(
                r.x.iter()
                    .all(|v| v.is_finite() && (0.0..=W_MAX).contains(v)),
                "{solver:?} {s:?}: {:?}",
                r.x
            );
            assert!(p.relative_error(&r.x).is_finite());
        }
    }
}

/// Very wide lobes (90°, 180°, the CLI maximum) and lobes far narrower than a working pixel: energies
/// stay finite and sum to the residual's power.
#[test]
fn very_wide_and_sub_pixel_lobes_keep_energy_finite_and_conserved() {
    let em = procedural_em(256);
    for width in [1e-4, 0.01, 90.0, 180.0] {
        let lights = vec![
            LocalLight::gaussian(DVec3::new(0.3, 0.9, 0.1).normalize(), width),
            LocalLight::gaussian(DVec3::new(-0.5, 0.2, 0.7).normalize(), width),
        ];
        let basis = Basis::new(
            BasisConfig {
                sh_order: Some(1),
                lights,
            },
            64,
            32,
        );
        for prof in &basis.profiles {
            assert!(prof.iter().all(|v| v.is_finite() && *v >= 0.0), "{width}");
        }
        let f = basis.factorize(&em);
        assert!(f
            .energies
            .iter()
            .flatten()
            .all(|v| v.is_finite() && *v >= 0.0));
        for s in Space::ALL {
            let p = basis.problem(&f, s);
            let r = fit::fit(&p, Solver::Exact, W_MAX, NmSettings::default());
            assert!(
                r.x.iter()
                    .all(|v| v.is_finite() && (0.0..=W_MAX).contains(v)),
                "{width} {s:?} {:?}",
                r.x
            );
        }
    }
}

/// SH order 0 (one coefficient) and order 8 (81), alone and with lights.
#[test]
fn sh_order_0_and_8_fit_finite_bounded() {
    let em = procedural_em(256);
    for order in [0usize, 8] {
        for n in [0usize, 3] {
            let mut s = settings(order, n, Solver::Exact, Space::Glossy);
            s.work_width = 64;
            let f = Fitter::new(s);
            assert_report_sane(&format!("order {order}, {n} lights"), &f, &em);
            let (fz, r) = f.fit_only(&em);
            assert_eq!(fz.sh.len(), sh::num_coeffs(order));
            assert_eq!(r.x.len(), 1 + n);
        }
    }
}

/// The PCA objective of a basis whose columns are all the same light (rank 1 of 3, plus order-0 SH):
/// the SVD drops the null directions, Nelder–Mead stays in the box and the rank is reported.
#[test]
fn pca_of_a_rank_deficient_basis_is_finite_and_reports_rank() {
    let d = DVec3::new(0.1, 0.8, 0.3).normalize();
    let lights = vec![LocalLight::gaussian(d, 15.0); 3];
    let basis = Basis::new(
        BasisConfig {
            sh_order: None,
            lights,
        },
        32,
        16,
    );
    let f = basis.factorize(&procedural_em(128));
    for s in Space::ALL {
        let p = basis.problem(&f, s);
        let q = p.normal();
        assert_eq!(fit::effective_rank(&q), 1, "{s:?}");
        let obj = PcaObjective::new(&p);
        let r = nelder_mead(&obj, 3, 0.0, W_MAX, NmSettings::default());
        assert!(r
            .x
            .iter()
            .all(|v| v.is_finite() && (0.0..=W_MAX).contains(v)));
        let e = solve_exact(&q, 0.0, W_MAX);
        assert_eq!(e.effective_rank, 1);
        assert!(p.relative_error(&e.x) <= p.relative_error(&r.x) + 1e-9);
    }
    // A fully zero problem (zero EM, zero basis response): rank 0, finite start point.
    let z = Quadratic {
        g: nalgebra::DMatrix::zeros(3, 3),
        b: DVector::zeros(3),
        yy: 0.0,
    };
    let r = solve_exact(&z, 0.0, W_MAX);
    assert_eq!(r.effective_rank, 0);
    assert!(r
        .x
        .iter()
        .all(|v| v.is_finite() && (0.0..=W_MAX).contains(v)));
}

// ---------------------------------------------------------------------------------------------
// Rotations.

/// `Σ c'_k Y_k(d) = Σ c_k Y_k(R⁻¹ d)` at a few directions: the definition of a rotated expansion.
fn assert_sh_rotation_exact(ctx: &str, r: &DMat3, order: usize) {
    let n = sh::num_coeffs(order);
    let c: Vec<[f64; 3]> = (0..n)
        .map(|k| [(k as f64 * 0.37).sin(), (k as f64 * 0.11).cos(), 1.0])
        .collect();
    let rc = ShRotation::new(r, order).apply(&c);
    for d in [
        DVec3::new(0.3, 0.5, -0.8).normalize(),
        DVec3::Y,
        DVec3::new(-1.0, 0.01, 0.2).normalize(),
    ] {
        let a = sh::eval_rgb(&rc, order, d);
        let b = sh::eval_rgb(&c, order, r.transpose() * d);
        assert!(
            (a[0] - b[0]).abs() < 1e-9 * (1.0 + b[0].abs()),
            "{ctx}: {a:?} vs {b:?}"
        );
        assert!((a[1] - b[1]).abs() < 1e-9 * (1.0 + b[1].abs()), "{ctx}");
    }
}

#[test]
fn half_turns_about_each_axis_rotate_sh_exactly() {
    for (name, axis) in [("X", DVec3::X), ("Y", DVec3::Y), ("Z", DVec3::Z)] {
        let r = DMat3::from_axis_angle(axis, std::f64::consts::PI);
        for order in [1, 2, 4, 8] {
            assert_sh_rotation_exact(&format!("180 deg about {name}, order {order}"), &r, order);
        }
        // Twice is the identity.
        let c: Vec<[f64; 3]> = (0..25).map(|k| [k as f64, 1.0, -(k as f64)]).collect();
        let rot = ShRotation::new(&r, 4);
        let back = rot.apply(&rot.apply(&c));
        for (a, b) in back.iter().zip(&c) {
            assert!(
                (a[0] - b[0]).abs() < 1e-9 && (a[2] - b[2]).abs() < 1e-9,
                "{name}"
            );
        }
    }
}

#[test]
fn near_gimbal_euler_inputs_give_orthonormal_continuous_rotations() {
    let at_gimbal = euler_deg(37.0, 90.0, -21.0);
    for pitch in [89.0, 89.999_999, 90.0, 90.000_001, 91.0, -90.0, 270.0] {
        let q = euler_deg(37.0, pitch, -21.0);
        // (Orthonormality is not checked: a matrix made from a unit quaternion has it by
        // construction. What relume adds is the Euler input and the SH rotation.)
        let m = to_mat3(&q);
        assert_sh_rotation_exact(&format!("pitch {pitch}"), &m, 4);
        if (pitch - 90.0f64).abs() < 1e-3 {
            // 1e-6 degrees of pitch move the rotation by 1.7e-8 rad: no jump at the singularity.
            assert!(
                q.angle_to(&at_gimbal) < 1e-7,
                "jump at pitch {pitch}: {}",
                q.angle_to(&at_gimbal)
            );
        }
    }
}

fn qkey(t: f64, q: [f64; 4]) -> RotationKey {
    RotationKey {
        t,
        yaw_deg: None,
        euler_deg: None,
        quaternion: Some(q),
        axis: None,
        angle_deg: None,
    }
}

/// A quaternion need not be unit length: any finite, non-zero scale is the same rotation, including
/// scales whose squares overflow or underflow in f64.
#[test]
fn quaternions_that_are_not_unit_length_normalise_at_any_scale() {
    let want = UnitQuaternion::from_axis_angle(&nalgebra::Vector3::y_axis(), 1.0);
    let c = want.quaternion().coords;
    let unit = [c.w, c.x, c.y, c.z];
    for s in [1e-200, 1e-10, 0.5, 3.0, 1e10, 1e200, f64::MAX / 2.0] {
        let q = unit.map(|v| v * s);
        let tr = RotationTrack::new(&[qkey(0.0, q)]).unwrap_or_else(|e| panic!("scale {s:e}: {e}"));
        assert!(tr.at(0.0).angle_to(&want) < 1e-12, "scale {s:e}");
    }
    for bad in [
        [0.0; 4],
        [f64::NAN, 1.0, 0.0, 0.0],
        [f64::INFINITY, 0.0, 0.0, 0.0],
    ] {
        let e = RotationTrack::new(&[qkey(0.0, bad)]).unwrap_err();
        assert!(e.to_string().contains("rotation key 0"), "{e}");
    }
}

/// Slerp between a quaternion and its antipode, at every fraction: the same rotation throughout.
#[test]
fn slerp_between_antipodal_quaternions_is_constant_at_every_fraction() {
    let q = euler_deg(-120.0, 33.0, 170.0);
    let neg = UnitQuaternion::new_unchecked(-*q.quaternion());
    for i in 0..=20 {
        let s = f64::from(i) / 20.0;
        let m = slerp(&q, &neg, s);
        assert!(m.quaternion().coords.iter().all(|v| v.is_finite()));
        assert!(m.angle_to(&q) < 1e-9, "s {s}");
    }
    // A track through an antipodal key pair does not spin a full turn between them.
    let c = q.quaternion().coords;
    let tr = RotationTrack::new(&[
        qkey(0.0, [c.w, c.x, c.y, c.z]),
        qkey(1.0, [-c.w, -c.x, -c.y, -c.z]),
    ])
    .unwrap();
    for i in 0..=10 {
        assert!(tr.at(f64::from(i) / 10.0).angle_to(&q) < 1e-9);
    }
}

// ---------------------------------------------------------------------------------------------
// Precision.

#[test]
fn f16_conversion_never_produces_inf() {
    let ok = [0.0f32, 1.0, 65504.0, -65504.0, 1e-8];
    let b = BasisPhotos {
        width: 1,
        height: 1,
        photos: vec![
            PhotoData::F32(vec![ok[0], ok[1], ok[2]]),
            PhotoData::F32(vec![ok[3], ok[4], 0.0]),
        ],
    };
    let h = b.to_f16().unwrap();
    for p in &h.photos {
        let PhotoData::F16(v) = p else {
            panic!("not f16")
        };
        assert!(v.iter().all(|x| x.is_finite()));
    }
    for (bad, sample) in [
        (65505.0f32, 1),
        (65520.0, 2),
        (-70000.0, 0),
        (f32::INFINITY, 1),
        (f32::NAN, 2),
        (1e9, 0),
    ] {
        let mut v = vec![1.0f32; 3];
        v[sample] = bad;
        let b = BasisPhotos {
            width: 1,
            height: 1,
            photos: vec![PhotoData::F32(vec![1.0; 3]), PhotoData::F32(v)],
        };
        match b.to_f16() {
            Err(RelightError::F16Overflow {
                index, sample: s, ..
            }) => {
                assert_eq!((index, s), (1, sample), "{bad}");
            }
            other => panic!("{bad}: {other:?}"),
        }
    }
}

/// 600 photographs summed in f32 (the kernel's accumulator) against the f64 reference: the error
/// stays within the f32 bound for a sum of positive terms (about N·ε relative, far tighter in
/// practice), with both paths and values spanning 1e-3..6e4.
#[test]
fn long_f32_relight_sums_stay_close_to_the_f64_reference() {
    let (w, h, n) = (40, 30, 600);
    let photos: Vec<PhotoData> = (0..n)
        .map(|k| {
            PhotoData::F32(
                (0..w * h * 3)
                    .map(|i| {
                        let e = ((i * 7 + k * 13) % 8) as i32 - 3;
                        (1.0 + ((i + k) % 97) as f32 / 97.0) * 10f32.powi(e).min(6e4)
                    })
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
        .map(|k| [0.1 + (k % 7) as f32 * 0.05, 0.3, 1.0 / (1 + k) as f32])
        .collect();
    let f16 = b.to_f16().unwrap();
    for basis in [&b, &f16] {
        let mut out = vec![0.0f32; w * h * 3];
        relight(basis, &coefs, &mut out).unwrap();
        let r = relight_reference(basis, &coefs);
        let worst = out
            .iter()
            .zip(&r)
            .map(|(a, e)| (*a as f64 - e).abs() / e.abs().max(1e-30))
            .fold(0.0, f64::max);
        assert!(
            worst < n as f64 * f32::EPSILON as f64,
            "worst rel err {worst}"
        );
        assert!(out.iter().all(|v| v.is_finite()));
        eprintln!("600-term f32 relight sum: worst rel err {worst:.2e}");
    }
}

#[test]
fn mismatched_basis_photographs_are_errors_naming_the_photograph() {
    let b = BasisPhotos {
        width: 4,
        height: 2,
        photos: vec![PhotoData::F32(vec![0.0; 24]), PhotoData::F32(vec![0.0; 21])],
    };
    let mut out = vec![0.0f32; 24];
    let e = relight(&b, &[[1.0; 3]; 2], &mut out).unwrap_err();
    assert_eq!(
        e,
        RelightError::SizeMismatch {
            index: 1,
            got: 21,
            expected: 24
        }
    );
    assert!(e.to_string().contains("photograph 1"), "{e}");
    let b = BasisPhotos {
        width: 4,
        height: 2,
        photos: vec![PhotoData::F32(vec![0.0; 24])],
    };
    let e = relight(&b, &[[1.0; 3]; 2], &mut out).unwrap_err();
    assert_eq!(
        e,
        RelightError::CountMismatch {
            photos: 1,
            coefs: 2
        }
    );
}

// ---------------------------------------------------------------------------------------------
// Temporal fits.

fn problems_of(em: &EnvMap, basis: &Basis) -> Quadratic {
    basis.problem(&basis.factorize(em), Space::Glossy).normal()
}

/// An EM sequence with a sudden cut (the procedural sky, then an interior-like map with one lamp):
/// λ = 0 follows the cut at once; a moderate λ converges to the new fit; λ → ∞ holds; the smoother
/// stays finite and bounded for every λ, 1e-300 and 1e300 included.
#[test]
fn sudden_cut_in_the_em_sequence_stays_finite_and_converges() {
    let basis = Basis::new(
        BasisConfig {
            sh_order: Some(2),
            lights: default_lights(6, 12.0),
        },
        32,
        16,
    );
    let a = problems_of(&procedural_em(128), &basis);
    let b = problems_of(&sky_with_sun(128, 64, 1e7), &basis);
    let qs: Vec<Quadratic> = (0..24)
        .map(|i| if i < 8 { a.clone() } else { b.clone() })
        .collect();
    let xa = solve_exact(&a, 0.0, W_MAX).x;
    let xb = solve_exact(&b, 0.0, W_MAX).x;
    let dist = |x: &[f64], y: &[f64]| {
        x.iter()
            .zip(y)
            .map(|(p, q)| (p - q).abs())
            .fold(0.0, f64::max)
    };
    assert!(dist(&xa, &xb) > 1e-2, "the cut changes the optimum");
    for lambda in [0.0, 1e-300, 1e-6, 1.0, 1e6, 1e300, f64::MAX] {
        let mut c = CausalFit::new(lambda, W_MAX);
        let xs: Vec<Vec<f64>> = qs.iter().map(|q| c.step(q).x).collect();
        for x in xs.iter().flatten() {
            assert!(
                x.is_finite() && (0.0..=W_MAX).contains(x),
                "causal λ {lambda:e}: {x}"
            );
        }
        if lambda <= 1e-6 {
            assert!(
                dist(&xs[8], &xb) < 1e-4,
                "λ {lambda:e} follows the cut at once"
            );
        }
        if lambda == 1.0 {
            assert!(
                dist(&xs[23], &xb) < dist(&xs[8], &xb),
                "λ 1 converges toward the new fit"
            );
        }
        if lambda >= 1e6 {
            assert!(
                dist(&xs[23], &xa) < 1e-3,
                "λ {lambda:e} holds the first fit"
            );
        }
        let sm = smooth_sequence(
            &qs,
            SmootherSettings {
                lambda,
                w_max: W_MAX,
                ..SmootherSettings::default()
            },
        );
        for x in sm.x.iter().flatten() {
            assert!(
                x.is_finite() && (0.0..=W_MAX).contains(x),
                "smoother λ {lambda:e}: {x}"
            );
        }
        if lambda >= 1e6 {
            assert!(
                weight_flicker(&sm.x) < 1e-3,
                "λ {lambda:e}: {}",
                weight_flicker(&sm.x)
            );
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Properties.

fn arb_rotation() -> impl Strategy<Value = DMat3> {
    (-1.0f64..1.0, -1.0f64..1.0, -1.0f64..1.0, -720.0f64..720.0).prop_map(|(x, y, z, a)| {
        let ax = DVec3::new(x, y, z);
        let ax = if ax.length() < 1e-3 {
            DVec3::Y
        } else {
            ax.normalize()
        };
        DMat3::from_axis_angle(ax, a.to_radians())
    })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn prop_sh_rotation_preserves_band_energy(r in arb_rotation(), order in 0usize..=8, seed in any::<u64>()) {
        let n = sh::num_coeffs(order);
        let c: Vec<[f64; 3]> = (0..n).map(|k| {
            let v = ((seed >> (k % 60)) as f64 * 1e-3 + k as f64).sin();
            [v, 1.0 - v, 0.5 * v]
        }).collect();
        let rc = ShRotation::new(&r, order).apply(&c);
        for l in 0..=order {
            for ch in 0..3 {
                let e = |c: &[[f64; 3]]| -> f64 { (l * l..(l + 1) * (l + 1)).map(|k| c[k][ch] * c[k][ch]).sum() };
                prop_assert!((e(&c) - e(&rc)).abs() <= 1e-9 * e(&c).max(1.0), "band {} ch {}", l, ch);
            }
        }
    }

    #[test]
    fn prop_nelder_mead_never_beats_the_exact_optimum(seed in 0u64..1000, iters in 1usize..120) {
        let p = nm_problem(seed);
        let obj = PcaObjective::new(&p);
        let k = p.a.ncols();
        let nm = |max_iter| nelder_mead(&obj, k, 0.0, W_MAX, NmSettings { max_iter, ..NmSettings::default() });
        let a = nm(iters);
        let b = nm(iters * 2);
        prop_assert!(a.x.iter().chain(&b.x).all(|v| v.is_finite() && (0.0..=W_MAX).contains(v)));
        prop_assert!(p.relative_error(&b.x).is_finite());
        // The box-constrained problem is convex, so the exact solver's optimum is the global
        // minimum: Nelder–Mead may not go below it at any iteration count. This checks both
        // solvers (a wrong active set in the exact solver, or NM leaving the box, fails it).
        let opt = p.relative_error(&solve_exact(&p.normal(), 0.0, W_MAX).x);
        for (n, x) in [(iters, &a.x), (2 * iters, &b.x)] {
            let e = p.relative_error(x);
            prop_assert!(e >= opt - 1e-9 * opt.max(1e-12), "{} iterations: {} below the optimum {}", n, e, opt);
        }
    }

    #[test]
    fn prop_relighting_is_linear_in_the_weights(
        a in -4.0f32..4.0, b in -4.0f32..4.0,
        c1 in proptest::collection::vec(-2.0f32..2.0, 9),
        c2 in proptest::collection::vec(-2.0f32..2.0, 9),
    ) {
        let photos = small_photos();
        let co = |c: &[f32]| -> Vec<[f32; 3]> { c.chunks(3).map(|v| [v[0], v[1], v[2]]).collect() };
        let (k1, k2) = (co(&c1), co(&c2));
        let mix: Vec<[f32; 3]> = k1.iter().zip(&k2).map(|(x, y)| [0, 1, 2].map(|i| a * x[i] + b * y[i])).collect();
        let run = |k: &[[f32; 3]]| { let mut o = vec![0.0f32; photos.width * photos.height * 3]; relight(&photos, k, &mut o).unwrap(); o };
        let (o1, o2, om) = (run(&k1), run(&k2), run(&mix));
        // Rounding bound: with u = 2^-24, each 3-term f32 sum errs by at most 3u·Σ|c||p| (γ_3),
        // the mixed coefficient by 2u·(|a c1| + |b c2|), and the final a·o1 + b·o2 by 2u; so the
        // difference is at most (3 + 3 + 2 + 2 + 2)u·S with S = Σ_j (|a c1_j| + |b c2_j|)·|p_j|,
        // the sum of magnitudes (cancellation makes |a o1| + |b o2| far smaller than S).
        let u = f32::EPSILON / 2.0;
        for i in 0..om.len() {
            let want = a * o1[i] + b * o2[i];
            let ch = i % 3;
            let s_mag: f32 = photos.photos.iter().enumerate().map(|(j, ph)| {
                let PhotoData::F32(v) = ph else { unreachable!() };
                (a.abs() * k1[j][ch].abs() + b.abs() * k2[j][ch].abs()) * v[i].abs()
            }).sum();
            prop_assert!((om[i] - want).abs() <= 12.0 * u * s_mag + f32::MIN_POSITIVE, "{} vs {} (S {})", om[i], want, s_mag);
        }
    }
}

fn small_photos() -> BasisPhotos {
    let (w, h) = (13, 7);
    BasisPhotos {
        width: w,
        height: h,
        photos: (0..3)
            .map(|k| {
                PhotoData::F32(
                    (0..w * h * 3)
                        .map(|i| ((i * 11 + k * 5) % 17) as f32 / 2.0)
                        .collect(),
                )
            })
            .collect(),
    }
}

/// A small least-squares problem drawn from `seed` (a sky-and-sun EM at a seed-dependent position).
fn nm_problem(seed: u64) -> relume::factor::LsProblem {
    use std::sync::OnceLock;
    static BASIS: OnceLock<Basis> = OnceLock::new();
    let basis = BASIS.get_or_init(|| {
        Basis::new(
            BasisConfig {
                sh_order: Some(1),
                lights: default_lights(4, 15.0),
            },
            16,
            8,
        )
    });
    let mut em = EnvMap::from_fn(32, 16, |d| [0.1 + 0.1 * d.y.max(0.0) as f32; 3]);
    let i = (seed as usize * 7919) % (32 * 16);
    em.pixels_mut()[i] = [100.0 + seed as f32, 50.0, 20.0];
    basis.problem(&basis.factorize(&em), Space::ALL[(seed % 3) as usize])
}
