//! Spherical harmonics: orthonormality, projection, closed forms and exact rotation.

use glam::{DMat3, DVec3};
use relume::envmap::EnvMap;
use relume::sh::{self, num_coeffs, ShEval, ShGrid, ShRotation};
use std::f64::consts::PI;

/// Gauss–Legendre nodes/weights on [-1, 1] by Newton iteration.
fn gauss_legendre(n: usize) -> (Vec<f64>, Vec<f64>) {
    let mut x = vec![0.0; n];
    let mut w = vec![0.0; n];
    for i in 0..n {
        let mut z = (PI * (i as f64 + 0.75) / (n as f64 + 0.5)).cos();
        for _ in 0..100 {
            let (mut p0, mut p1) = (1.0, z);
            for k in 2..=n {
                let p2 = ((2 * k - 1) as f64 * z * p1 - (k - 1) as f64 * p0) / k as f64;
                p0 = p1;
                p1 = p2;
            }
            let dp = n as f64 * (z * p1 - p0) / (z * z - 1.0);
            let dz = p1 / dp;
            z -= dz;
            if dz.abs() < 1e-15 {
                break;
            }
        }
        let (mut p0, mut p1) = (1.0, z);
        for k in 2..=n {
            let p2 = ((2 * k - 1) as f64 * z * p1 - (k - 1) as f64 * p0) / k as f64;
            p0 = p1;
            p1 = p2;
        }
        let dp = n as f64 * (z * p1 - p0) / (z * z - 1.0);
        x[i] = z;
        w[i] = 2.0 / ((1.0 - z * z) * dp * dp);
    }
    (x, w)
}

/// Exact quadrature for band-limited products up to degree 2*order: GL in cos(theta) about +Y,
/// uniform in azimuth.
fn quadrature(order: usize) -> Vec<(DVec3, f64)> {
    let nt = order + 2;
    let np = 2 * order + 3;
    let (x, w) = gauss_legendre(nt);
    let mut q = Vec::new();
    for i in 0..nt {
        let ct = x[i];
        let st = (1.0 - ct * ct).sqrt();
        for j in 0..np {
            let phi = 2.0 * PI * j as f64 / np as f64;
            q.push((
                DVec3::new(st * phi.cos(), ct, st * phi.sin()),
                w[i] * 2.0 * PI / np as f64,
            ));
        }
    }
    q
}

#[test]
fn orthonormal_by_quadrature_up_to_order_8() {
    let order = 8;
    let e = ShEval::new(order);
    let nc = num_coeffs(order);
    let mut gram = vec![0.0; nc * nc];
    let mut y = vec![0.0; nc];
    for (d, w) in quadrature(order) {
        e.eval(d, &mut y);
        for a in 0..nc {
            for b in 0..nc {
                gram[a * nc + b] += w * y[a] * y[b];
            }
        }
    }
    for a in 0..nc {
        for b in 0..nc {
            let want = if a == b { 1.0 } else { 0.0 };
            assert!(
                (gram[a * nc + b] - want).abs() < 1e-11,
                "<Y{a},Y{b}> = {}",
                gram[a * nc + b]
            );
        }
    }
}

#[test]
fn low_bands_match_closed_forms() {
    let d = DVec3::new(0.3, -0.5, 0.81).normalize();
    let y = sh::eval_basis_vec(2, d);
    let (x, yy, z) = (d.x, d.y, d.z);
    let c0 = 0.5 / PI.sqrt();
    let c1 = (3.0 / (4.0 * PI)).sqrt();
    // +Y is the polar axis: Y10 ∝ y, Y1-1 ∝ x, Y11 ∝ z (SH frame (xs,ys,zs) = (z,x,y)).
    let want = [
        c0,
        c1 * x,
        c1 * yy,
        c1 * z,
        0.5 * (15.0 / PI).sqrt() * z * x,
        0.5 * (15.0 / PI).sqrt() * x * yy,
        0.25 * (5.0 / PI).sqrt() * (3.0 * yy * yy - 1.0),
        0.5 * (15.0 / PI).sqrt() * z * yy,
        0.25 * (15.0 / PI).sqrt() * (z * z - x * x),
    ];
    for k in 0..9 {
        assert!(
            (y[k] - want[k]).abs() < 1e-12,
            "Y{k}: {} vs {}",
            y[k],
            want[k]
        );
    }
}

fn band_limited_em(order: usize, w: usize) -> (Vec<[f64; 3]>, EnvMap) {
    let nc = num_coeffs(order);
    let coeffs: Vec<[f64; 3]> = (0..nc)
        .map(|k| {
            [
                ((k * 7 + 3) % 11) as f64 / 11.0 - 0.4,
                ((k * 5 + 1) % 13) as f64 / 13.0 - 0.5,
                (k as f64 * 0.37).sin(),
            ]
        })
        .collect();
    let em = EnvMap::from_fn(w, w / 2, |d| {
        let v = sh::eval_rgb(&coeffs, order, d);
        [v[0] as f32, v[1] as f32, v[2] as f32]
    });
    (coeffs, em)
}

#[test]
fn projection_recovers_band_limited_coefficients() {
    let order = 4;
    let (coeffs, em) = band_limited_em(order, 512);
    let got = ShGrid::new(512, 256, order + 2).project(&em);
    for k in 0..num_coeffs(order + 2) {
        for ch in 0..3 {
            let want = if k < coeffs.len() { coeffs[k][ch] } else { 0.0 };
            // midpoint quadrature on a 512x256 grid + f32 pixels
            assert!(
                (got[k][ch] - want).abs() < 2e-3,
                "c{k}[{ch}] {} vs {want}",
                got[k][ch]
            );
        }
    }
}

fn rot(axis: DVec3, deg: f64) -> DMat3 {
    DMat3::from_axis_angle(axis.normalize(), deg.to_radians())
}

#[test]
fn rotating_coefficients_equals_projecting_the_rotated_em() {
    let order = 6;
    let (coeffs, _) = band_limited_em(order, 8);
    for r in [
        rot(DVec3::Y, 37.0),
        rot(DVec3::X, 90.0),
        rot(DVec3::new(1.0, 2.0, -0.5), 123.0),
        rot(DVec3::Z, 180.0),
    ] {
        let rc = ShRotation::new(&r, order).apply(&coeffs);
        // f'(d) = f(R^-1 d), evaluated exactly at random directions.
        for d in relume::lights::sphere_layout(200) {
            let want = sh::eval_rgb(&coeffs, order, r.transpose() * d);
            let got = sh::eval_rgb(&rc, order, d);
            for ch in 0..3 {
                assert!(
                    (want[ch] - got[ch]).abs() < 1e-10,
                    "{r:?} {d:?}: {want:?} vs {got:?}"
                );
            }
        }
        // and against projecting a resampled rotated EM (quadrature accuracy)
        let em = EnvMap::from_fn(256, 128, |d| {
            let v = sh::eval_rgb(&coeffs, order, r.transpose() * d);
            [v[0] as f32, v[1] as f32, v[2] as f32]
        });
        let proj = sh::project(&em, order);
        for k in 0..coeffs.len() {
            assert!(
                (proj[k][0] - rc[k][0]).abs() < 5e-3,
                "k={k} {} vs {}",
                proj[k][0],
                rc[k][0]
            );
        }
    }
}

#[test]
fn rotations_compose_and_invert_and_preserve_band_energy() {
    let order = 8;
    let (coeffs, _) = band_limited_em(order, 8);
    let a = rot(DVec3::new(0.2, 1.0, 0.3), 71.0);
    let b = rot(DVec3::new(-1.0, 0.1, 0.4), -33.0);
    let ab = ShRotation::new(&(a * b), order).apply(&coeffs);
    let a_b = ShRotation::new(&a, order).apply(&ShRotation::new(&b, order).apply(&coeffs));
    let back =
        ShRotation::new(&a.transpose(), order).apply(&ShRotation::new(&a, order).apply(&coeffs));
    for k in 0..coeffs.len() {
        for ch in 0..3 {
            assert!((ab[k][ch] - a_b[k][ch]).abs() < 1e-10);
            assert!((back[k][ch] - coeffs[k][ch]).abs() < 1e-10);
        }
    }
    for l in 0..=order {
        let e =
            |c: &[[f64; 3]]| -> f64 { (l * l..(l + 1) * (l + 1)).map(|k| c[k][0] * c[k][0]).sum() };
        assert!(
            (e(&coeffs) - e(&ab)).abs() < 1e-10 * e(&coeffs).max(1.0),
            "band {l}"
        );
    }
}

#[test]
fn identity_rotation_is_identity() {
    let (coeffs, _) = band_limited_em(5, 8);
    let r = ShRotation::new(&DMat3::IDENTITY, 5).apply(&coeffs);
    for k in 0..coeffs.len() {
        assert!((r[k][1] - coeffs[k][1]).abs() < 1e-14);
    }
}

#[test]
fn stage_pattern_is_in_unit_range_and_unscales_exactly() {
    let dirs = relume::lights::sphere_layout(253);
    for k in 0..num_coeffs(4) {
        let (pat, sp) = sh::stage_pattern(4, k, &dirs);
        let y: Vec<f64> = dirs.iter().map(|d| sh::eval_basis_vec(4, *d)[k]).collect();
        for (p, v) in pat.iter().zip(&y) {
            assert!((0.0..=1.0).contains(p));
            assert!((sp.unscale(*p) - v).abs() < 1e-12, "k={k}");
        }
    }
    let (p0, s0) = sh::stage_pattern(2, 0, &dirs);
    assert!(p0.iter().all(|&p| p == 1.0) && s0.offset == 0.0);
}

#[test]
fn clamped_cosine_bands_match_ramamoorthi_hanrahan() {
    assert!((sh::clamped_cosine_band(0) - PI).abs() < 1e-15);
    assert!((sh::clamped_cosine_band(1) - 2.0 * PI / 3.0).abs() < 1e-15);
    assert!((sh::clamped_cosine_band(2) - PI / 4.0).abs() < 1e-15);
    assert_eq!(sh::clamped_cosine_band(3), 0.0);
    assert!((sh::clamped_cosine_band(4) + PI / 24.0).abs() < 1e-15);
}
