//! The simulator's `antialias` effect, pixels that integrate their area as a sensor's
//! do. Without it a pixel is one ray through its centre, so an outline is a hard staircase that
//! flips whole pixels under sub-pixel motion: the motion measurements' silhouette band was
//! dominated by that, not by anything a camera would record (README, motion section).

use relume::sim::conditions::Condition;
use relume::sim::image::Image;
use relume::sim::render::Renderer;
use relume::sim::scene::Scene;
use relume::stage::load_stage;
use std::path::Path;

fn sphere(px: usize) -> Scene {
    let mut s = Scene::load("sphere").unwrap();
    s.camera.width = px;
    s.camera.height = px;
    s
}

fn uniform_render(scene: &Scene) -> (Image, u64) {
    let stage = load_stage("ls156").unwrap();
    let r = Renderer::new(scene, &stage, 0.0);
    let img = r.render_weighted(&Condition::uniform(&stage).led_powers(&stage));
    (img, r.ray_counts().primary)
}

/// Box-filters `img` by `k` in each axis.
fn box_down(img: &Image, k: usize) -> Image {
    let (w, h) = (img.width / k, img.height / k);
    let mut data = vec![[0.0f32; 3]; w * h];
    for y in 0..img.height {
        for x in 0..img.width {
            let p = img.data[y * img.width + x];
            let o = &mut data[(y / k) * w + x / k];
            for c in 0..3 {
                o[c] += p[c] / (k * k) as f32;
            }
        }
    }
    Image {
        width: w,
        height: h,
        data,
    }
}

fn rms_diff(a: &Image, b: &Image) -> f64 {
    let s: f64 = a
        .data
        .iter()
        .zip(&b.data)
        .flat_map(|(p, q)| (0..3).map(move |c| f64::from(p[c] - q[c]).powi(2)))
        .sum();
    (s / (3 * a.data.len()) as f64).sqrt()
}

#[test]
fn without_the_effect_a_pixel_is_one_ray_and_the_parameters_cost_nothing() {
    let plain = sphere(24);
    assert!(!plain.effects.antialias);
    let (a, rays) = uniform_render(&plain);
    assert_eq!(rays, 24 * 24);
    let mut unlisted = plain.clone();
    unlisted.antialias.samples = 16; // parameters of an effect the scene does not name
    let (b, rays_b) = uniform_render(&unlisted);
    assert_eq!(rays_b, 24 * 24);
    assert_eq!(a, b, "bit-identical");
    let mut on = plain.clone();
    on.effects.antialias = true;
    on.antialias.samples = 9;
    assert_eq!(uniform_render(&on).1, 9 * 24 * 24);
}

#[test]
fn area_sampled_pixels_converge_to_the_pixel_integral_at_the_outline() {
    // The reference pixel integral: a one-ray render at 8x the resolution, box-filtered 8x8
    // (each pixel's area sampled at 64 regular points).
    let px = 32;
    let (fine, _) = uniform_render(&sphere(px * 8));
    let reference = box_down(&fine, 8);
    let (point, _) = uniform_render(&sphere(px));
    let mut aa = sphere(px);
    aa.effects.antialias = true;
    aa.antialias.samples = 16;
    let (area, _) = uniform_render(&aa);
    let (e1, e16) = (rms_diff(&point, &reference), rms_diff(&area, &reference));
    eprintln!("RMS vs the pixel integral: 1 ray {e1:.5}, 16 rays {e16:.5}");
    // The error is at the outline (an edge crossing the pixel). Jittered stratified sampling of a
    // straight edge with n rays has an RMS coverage error ~ n^(-3/4) of one ray's (1/8 at n = 16;
    // the 8x8 reference adds ~64^(-3/4) = 1/22); 1/4 leaves room for the curved edge.
    assert!(e16 <= 0.25 * e1, "16 rays {e16} vs 1 ray {e1}");
    // The outline's pixels are partly covered: values strictly between black and the interior.
    let lum = |p: &[f32; 3]| p[0] + p[1] + p[2];
    let partial = |im: &Image| {
        let max = im.data.iter().map(lum).fold(0.0f32, f32::max);
        im.data
            .iter()
            .filter(|p| lum(p) > 0.0 && lum(p) < 0.2 * max)
            .count()
    };
    assert!(
        partial(&area) > partial(&point),
        "{} vs {}",
        partial(&area),
        partial(&point)
    );
}

#[test]
fn a_non_square_ray_count_is_refused_with_its_key() {
    let text = include_str!("../../configs/scenes/sphere.toml").replace(
        "effects = [\"shadows\"]",
        "effects = [\"shadows\", \"antialias\"]\n[antialias]\nsamples = 5",
    );
    let err = Scene::from_toml(&text, Path::new("t.toml"), None)
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(
        err.contains("antialias.samples") && err.contains('5'),
        "{err}"
    );
    let ok = text.replace("samples = 5", "samples = 4");
    let s = Scene::from_toml(&ok, Path::new("t.toml"), None).unwrap();
    assert!(s.effects.antialias && s.antialias.samples == 4);
    let unknown = text.replace("samples = 5", "rays = 4");
    let err = Scene::from_toml(&unknown, Path::new("t.toml"), None)
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(err.contains("rays"), "{err}");
}
