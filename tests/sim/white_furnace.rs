//! The simulator's LEDs conserve energy. A uniform white EM through the 253-LED
//! stage (ls253, full sphere) must give each surface point its exact directional albedo: for a
//! Lambert sphere (albedo ρ everywhere) and for a GGX conductor (α = 0.1, F = 1, no diffuse layer),
//! whose exact albedo is computed here by a fine quadrature independent of `src/sim/render.rs`.
//! Before the fix the LED-area widening (`α² + Ω/π` in both D and G) left the metal at about
//! 0.94–0.98 of its albedo, and darkest at grazing angles.

use glam::DVec3;
use relume::envmap::EnvMap;
use relume::sim::render::{ground_truth, Renderer};
use relume::sim::scene::Scene;
use relume::stage::load_stage;
use std::f64::consts::PI;
use std::path::Path;

/// The bound on the furnace, relative to the exact albedo (Lambert: every pixel; GGX: every ring
/// of n·v and the whole disc).
const TOL: f64 = 0.005;
/// Pixels per side of the test image.
const SIDE: usize = 96;

fn sphere_scene(material: &str) -> Scene {
    let text = format!(
        "name = \"furnace\"\neffects = [\"specular\"]\n[camera]\neye = [0.0, 0.0, 4.2]\n\
         target = [0.0, 0.0, 0.0]\nfov_deg = 30.0\nwidth = {SIDE}\nheight = {SIDE}\n\
         [materials.m]\n{material}\n[[objects]]\nname = \"ball\"\n\
         shape = {{ type = \"sphere\", radius = 1.0 }}\nmaterial = \"m\"\n"
    );
    Scene::from_toml(&text, Path::new("<furnace>"), None).unwrap()
}

/// Per pixel that sees the sphere: `(n · v, value of channel 0)` under a uniform white EM.
fn furnace(scene: &Scene) -> Vec<(f64, f64)> {
    let stage = load_stage("ls253").unwrap();
    assert_eq!(stage.len(), 253);
    let r = Renderer::new(scene, &stage, 0.0);
    let olat = r.render_olat();
    // At the stage's cell grid (1024 × 512) the uniform map integrates to each cell's solid angle.
    let env = EnvMap::from_pixels(1024, 512, vec![[1.0; 3]; 1024 * 512]);
    let img = ground_truth(&stage, &olat, &env);
    let mut out = Vec::new();
    for y in 0..SIDE {
        for x in 0..SIDE {
            let ray = r.primary_ray(x, y);
            // Unit sphere at the origin.
            let b = ray.o.dot(ray.d);
            let c = ray.o.length_squared() - 1.0;
            let disc = b * b - c;
            if disc <= 0.0 {
                continue;
            }
            let t = -b - disc.sqrt();
            let n = (ray.o + ray.d * t).normalize();
            let mu = n.dot(-ray.d);
            out.push((mu, f64::from(img.data[y * SIDE + x][0])));
        }
    }
    out
}

/// Smith-GGX (height-uncorrelated, as the simulator states its model) with F = 1: the directional
/// albedo `∫ D G (v·h) / (n·v) dω_h` over half vectors whose mirrored light direction is above the
/// surface, by the midpoint rule in `u = tan²θ_h / (α² + tan²θ_h)` (the variable in which `D cos θ_h
/// dω_h` is uniform) × 1024 and in azimuth × 512 (it agrees within 0.15% with a 4096 × 1024 grid, whose values
/// are 0.9883, 0.9691 and 0.9019 at n·v = 1, 0.5, 0.2): well
/// finer than the 0.5% asked.
fn ggx_albedo(alpha: f64, mu: f64) -> f64 {
    let a2 = alpha * alpha;
    let g1 = |x: f64| 2.0 * x / (x + (a2 + (1.0 - a2) * x * x).sqrt());
    let v = DVec3::new((1.0 - mu * mu).max(0.0).sqrt(), mu, 0.0);
    let (nu, nphi) = (1024, 512);
    let mut s = 0.0;
    for i in 0..nu {
        let u = (i as f64 + 0.5) / nu as f64;
        let t = alpha * (u / (1.0 - u)).sqrt();
        let ct = 1.0 / (1.0 + t * t).sqrt();
        let st = t * ct;
        for k in 0..nphi {
            let phi = 2.0 * PI * (k as f64 + 0.5) / nphi as f64;
            let h = DVec3::new(st * phi.cos(), ct, st * phi.sin());
            let vh = h.dot(v);
            let ly = 2.0 * vh * h.y - v.y;
            if vh > 0.0 && ly > 0.0 {
                s += g1(ly) * g1(mu) * vh / (mu * ct);
            }
        }
    }
    s / (nu * nphi) as f64
}

/// Ratio of the furnace to the exact albedo per ring of `n·v` (ten rings of 0.1) and over the
/// whole disc. Rings, not pixels: the simulator averages each LED's cell with a few dozen lobe
/// samples per pixel, so single pixels carry sampling noise; energy conservation is a statement
/// about the mean.
fn rings(px: &[(f64, f64)], exact: impl Fn(f64) -> f64) -> (Vec<(f64, f64, usize)>, f64) {
    let mut acc = vec![(0.0, 0.0, 0usize); 10];
    for &(mu, v) in px {
        let k = ((mu * 10.0) as usize).min(9);
        acc[k].0 += v;
        acc[k].1 += exact(mu);
        acc[k].2 += 1;
    }
    let total = px.iter().map(|p| p.1).sum::<f64>() / px.iter().map(|p| exact(p.0)).sum::<f64>();
    (
        acc.iter()
            .enumerate()
            .map(|(k, a)| (k as f64 / 10.0, a.0 / a.1.max(1e-300), a.2))
            .collect(),
        total,
    )
}

#[test]
fn lambert_sphere_gets_its_albedo_at_every_pixel() {
    let rho = 0.8;
    let px = furnace(&sphere_scene(
        "type = \"lambert\"\nalbedo = [0.8, 0.8, 0.8]",
    ));
    assert!(px.len() > 1000);
    let worst = px
        .iter()
        .map(|p| (p.1 / rho - 1.0).abs())
        .fold(0.0f64, f64::max);
    println!("Lambert: worst pixel off by {worst:.5}");
    assert!(worst <= TOL, "Lambert furnace off by {worst}");
}

#[test]
fn ggx_conductor_gets_its_directional_albedo() {
    let alpha: f64 = 0.1;
    // roughness = √α (alpha = roughness²); F = 1 (color 1); no diffuse layer.
    let px = furnace(&sphere_scene(&format!(
        "type = \"mirror\"\ncolor = [1.0, 1.0, 1.0]\nroughness = {}\nalbedo = [0.0, 0.0, 0.0]",
        alpha.sqrt()
    )));
    // The exact albedo on a table of n·v (it is smooth in n·v; linear interpolation on 100 steps
    // is far inside the bound).
    let table: Vec<f64> = (0..=100)
        .map(|i| ggx_albedo(alpha, (i as f64 / 100.0).max(1e-3)))
        .collect();
    let exact = |mu: f64| {
        let x = mu.clamp(0.0, 1.0) * 100.0;
        let i = (x as usize).min(99);
        let f = x - i as f64;
        table[i] * (1.0 - f) + table[i + 1] * f
    };
    println!(
        "exact GGX albedo: n·v = 1: {:.4}, 0.5: {:.4}, 0.2: {:.4}",
        exact(1.0),
        exact(0.5),
        exact(0.2)
    );
    let (r, total) = rings(&px, exact);
    for (lo, ratio, count) in &r {
        println!(
            "  n·v in [{lo:.1}, {:.1}): {ratio:.4} of the albedo ({count} px)",
            lo + 0.1
        );
    }
    println!("  whole disc: {total:.4}");
    assert!((total - 1.0).abs() <= TOL, "whole disc at {total}");
    for (lo, ratio, count) in &r {
        assert!(
            (ratio - 1.0).abs() <= TOL,
            "ring n·v ≥ {lo}: {ratio} of the albedo over {count} px"
        );
    }
}
