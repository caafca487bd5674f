//! EMs over time: slerp, accumulated rotations, analytic vs explicit rotated factorisation, and the
//! temporally regularised fits.

use glam::{DMat3, DVec3};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use relume::factor::{Basis, BasisConfig, Space};
use relume::fit::solve_exact;
use relume::lights::default_lights;
use relume::method::procedural_em;
use relume::rotation::{euler_deg, slerp, to_mat3, RotatingEm, RotationKey, RotationTrack};
use relume::sh::ShRotation;
use relume::temporal::{
    sequence_objective, smooth_sequence, weight_flicker, CausalFit, SmootherSettings,
};

fn close_rot(a: &DMat3, b: &DMat3, tol: f64) -> bool {
    (0..3).all(|c| (a.col(c) - b.col(c)).abs().max_element() < tol)
}

#[test]
fn slerp_handles_antipodal_and_identical_quaternions() {
    let q = euler_deg(40.0, 10.0, -5.0);
    let neg = UnitQuaternion::new_unchecked(-*q.quaternion());
    let m = slerp(&q, &neg, 0.5);
    assert!(close_rot(&to_mat3(&m), &to_mat3(&q), 1e-12));
    let half = slerp(
        &UnitQuaternion::identity(),
        &euler_deg(180.0, 0.0, 0.0),
        0.5,
    );
    assert!(
        close_rot(&to_mat3(&half), &to_mat3(&euler_deg(90.0, 0.0, 0.0)), 1e-12)
            || close_rot(
                &to_mat3(&half),
                &to_mat3(&euler_deg(-90.0, 0.0, 0.0)),
                1e-12
            )
    );
    assert!(slerp(&q, &q, 0.3)
        .quaternion()
        .coords
        .iter()
        .all(|v| v.is_finite()));
}

#[test]
fn rotation_keys_validate_and_normalise() {
    let k = |t: f64, q: Option<[f64; 4]>| RotationKey {
        t,
        yaw_deg: None,
        euler_deg: None,
        quaternion: q,
        axis: None,
        angle_deg: None,
    };
    assert!(RotationTrack::new(&[k(0.0, Some([0.0; 4]))]).is_err());
    assert!(RotationTrack::new(&[k(1.0, None), k(1.0, None)]).is_err());
    // A non-unit quaternion is normalised.
    let tr = RotationTrack::new(&[k(0.0, Some([2.0, 0.0, 2.0, 0.0]))]).unwrap();
    let want = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), std::f64::consts::FRAC_PI_2);
    assert!(tr.at(0.0).angle_to(&want) < 1e-12);
    // Near-gimbal Euler input (pitch 90) still gives an orthonormal rotation.
    let g = to_mat3(&euler_deg(30.0, 90.0, 20.0));
    assert!((g.determinant() - 1.0).abs() < 1e-12);
    let _ = Quaternion::<f64>::identity();
}

#[test]
fn ten_thousand_small_sh_rotation_steps_match_the_direct_rotation() {
    let order = 4;
    let coeffs: Vec<[f64; 3]> = (0..25)
        .map(|k| {
            [
                (k as f64 * 0.7).sin(),
                (k as f64 * 1.3).cos(),
                0.1 * k as f64,
            ]
        })
        .collect();
    let axis = DVec3::new(0.3, 1.0, -0.2).normalize();
    let steps = 10_000;
    let total = 250.0f64;
    let small = ShRotation::new(
        &DMat3::from_axis_angle(axis, (total / steps as f64).to_radians()),
        order,
    );
    let mut c = coeffs.clone();
    for _ in 0..steps {
        c = small.apply(&c);
    }
    let direct =
        ShRotation::new(&DMat3::from_axis_angle(axis, total.to_radians()), order).apply(&coeffs);
    let err = c
        .iter()
        .zip(&direct)
        .map(|(a, b)| (a[0] - b[0]).abs().max((a[2] - b[2]).abs()))
        .fold(0.0, f64::max);
    assert!(err < 1e-9, "accumulated error {err}");
}

#[test]
fn analytic_rotated_factorisation_matches_explicitly_rotated_em_over_a_full_turn() {
    // A smooth stand-in for a sky with a sun (a 3-degree Gaussian hot spot): point sampling of the
    // explicitly rotated map is then accurate, so the comparison measures the analytic path. (With
    // the procedural map's hard-edged 0.8-degree sun, the explicit path's own pixel quantisation moves
    // its DC term by about 3% from angle to angle, while the analytic path keeps it fixed.)
    let sun = DVec3::new(0.45, 0.6, -0.66).normalize();
    let smooth = move |d: DVec3| -> [f32; 3] {
        let s = 2000.0 * ((d.dot(sun) - 1.0) / (3f64.to_radians().powi(2))).exp();
        let sky = 0.5 + 0.5 * d.y.max(0.0);
        [
            (sky + s) as f32,
            (sky + 0.9 * s) as f32,
            (sky * 1.3 + 0.7 * s) as f32,
        ]
    };
    let em = relume::envmap::EnvMap::from_fn(1024, 512, smooth);
    let basis = Basis::new(
        BasisConfig {
            sh_order: Some(2),
            lights: default_lights(11, 12.0),
        },
        64,
        32,
    );
    let rem = RotatingEm::new(&basis, &em);
    let mut worst_sh = 0.0f64;
    let mut worst_fit = 0.0f64;
    for deg in (0..360).step_by(30) {
        let r = to_mat3(&euler_deg(deg as f64, 12.0, 0.0));
        let fa = rem.factorize(&basis, &r);
        let fe = basis.factorize(&relume::envmap::EnvMap::from_fn(1024, 512, |d| {
            smooth(r.transpose() * d)
        }));
        let norm: f64 = fe.sh.iter().map(|c| c[1] * c[1]).sum::<f64>().sqrt();
        let d: f64 = fa
            .sh
            .iter()
            .zip(&fe.sh)
            .map(|(a, b)| (a[1] - b[1]).powi(2))
            .sum::<f64>()
            .sqrt();
        worst_sh = worst_sh.max(d / norm);
        // The fitted approximation seen by a glossy surface agrees.
        let pa = basis.problem(&fa, Space::Glossy);
        let pe = basis.problem(&fe, Space::Glossy);
        let xa = solve_exact(&pa.normal(), 0.0, 4.0).x;
        let xe = solve_exact(&pe.normal(), 0.0, 4.0).x;
        let ya = &pa.a * nalgebra::DVector::from_vec(xa);
        let ye = &pe.a * nalgebra::DVector::from_vec(xe);
        worst_fit = worst_fit.max((&ya - &ye).norm() / ye.norm());
    }
    // Stated tolerances (measured: 3e-4 and 8e-4): SH coefficients within 0.2%, the fitted
    // glossy-prefiltered approximation within 1%.
    assert!(worst_sh < 2e-3, "SH mismatch {worst_sh}");
    assert!(worst_fit < 1e-2, "fit mismatch {worst_fit}");
    eprintln!(
        "rotated factorisation: SH rel diff {worst_sh:.4}, fitted glossy rel diff {worst_fit:.4}"
    );
}

fn rotating_problems(n: usize) -> Vec<relume::fit::Quadratic> {
    let em = procedural_em(256);
    let basis = Basis::new(
        BasisConfig {
            sh_order: Some(2),
            lights: default_lights(11, 12.0),
        },
        64,
        32,
    );
    let rem = RotatingEm::new(&basis, &em);
    let track = RotationTrack::spin_y(90.0, 1.0);
    (0..n)
        .map(|i| {
            basis
                .problem(
                    &rem.factorize(&basis, &to_mat3(&track.at(i as f64 / n as f64))),
                    Space::Glossy,
                )
                .normal()
        })
        .collect()
}

#[test]
fn lambda_zero_equals_independent_fits_and_larger_lambda_lowers_flicker() {
    let qs = rotating_problems(24);
    let indep: Vec<Vec<f64>> = qs.iter().map(|q| solve_exact(q, 0.0, 4.0).x).collect();
    let mut c0 = CausalFit::new(0.0, 4.0);
    let causal0: Vec<Vec<f64>> = qs.iter().map(|q| c0.step(q).x).collect();
    assert_eq!(causal0, indep);
    let s0 = smooth_sequence(
        &qs,
        SmootherSettings {
            lambda: 0.0,
            ..Default::default()
        },
    );
    assert_eq!(s0.x, indep);
    let mut last = weight_flicker(&indep);
    for lambda in [0.1, 1.0, 10.0] {
        let mut c = CausalFit::new(lambda, 4.0);
        let xc: Vec<Vec<f64>> = qs.iter().map(|q| c.step(q).x).collect();
        let fc = weight_flicker(&xc);
        let sm = smooth_sequence(
            &qs,
            SmootherSettings {
                lambda,
                ..Default::default()
            },
        );
        assert!(sm.converged, "smoother did not converge at lambda {lambda}");
        let fs = weight_flicker(&sm.x);
        eprintln!(
            "lambda {lambda}: flicker independent {:.4} causal {fc:.4} smoother {fs:.4}",
            weight_flicker(&indep)
        );
        assert!(
            fc < last + 1e-12,
            "causal flicker {fc} did not fall (was {last})"
        );
        // The smoother is the joint optimum: never above the causal path's joint objective.
        assert!(
            sequence_objective(&qs, &sm.x, lambda)
                <= sequence_objective(&qs, &xc, lambda) * (1.0 + 1e-6)
        );
        for x in sm.x.iter().flatten() {
            assert!((0.0..=4.0).contains(x));
        }
        last = fc;
    }
}

#[test]
fn huge_lambda_gives_constant_weights() {
    let qs = rotating_problems(8);
    let sm = smooth_sequence(
        &qs,
        SmootherSettings {
            lambda: 1e9,
            ..Default::default()
        },
    );
    assert!(weight_flicker(&sm.x) < 1e-4, "{}", weight_flicker(&sm.x));
    let mut c = CausalFit::new(1e30, 4.0);
    let first = c.step(&qs[0]).x;
    for q in &qs[1..] {
        let x = c.step(q).x;
        assert!(x.iter().zip(&first).all(|(a, b)| (a - b).abs() < 1e-6));
    }
}
