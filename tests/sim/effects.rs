//! Effect skipping and effect behaviour: an effect that cannot change the image leaves it
//! bit-identical (and costs nothing), a listed effect changes the image where it should, noise is
//! seeded and deterministic, motion moves the subject only when listed.

use relume::sim::conditions::Condition;
use relume::sim::image::{relative_rmse, Image};
use relume::sim::render::{photograph, OlatStack, Renderer};
use relume::sim::scene::{Effects, Scene};
use relume::sim::stage::Stage;
use relume::stage::load_stage;
use std::time::Instant;

fn small(name: &str, res: usize) -> Scene {
    let mut s = Scene::load(name).unwrap();
    s.camera.width = res;
    s.camera.height = res;
    s
}

fn olat(scene: &Scene, stage: &Stage) -> OlatStack {
    Renderer::new(scene, stage, 0.0).render_olat()
}

fn uniform(scene: &Scene, stage: &Stage) -> Image {
    olat(scene, stage).weighted(&Condition::uniform(stage).led_powers(stage))
}

#[test]
fn shadows_and_bounces_on_a_single_convex_sphere_are_skipped_and_bit_identical() {
    let stage = load_stage("ls156").unwrap();
    let base = small("sphere", 48);
    assert!(base.effects.shadows, "the built-in sphere lists shadows");
    let r = Renderer::new(&base, &stage, 0.0);
    assert!(
        !r.flags().shadow_rays && !r.flags().interreflection,
        "no shadow or bounce rays"
    );
    let with = r.render_olat();
    let mut none = base.clone();
    none.effects = Effects::default();
    let mut all = base.clone();
    all.effects.interreflection = true;
    all.effects.subsurface = true; // no material has wrap > 0
    all.effects.specular = true; // no material has a specular layer
    assert_eq!(olat(&none, &stage), with);
    assert_eq!(olat(&all, &stage), with);
}

#[test]
fn shadows_change_the_plant() {
    let stage = load_stage("ls156").unwrap();
    let on = small("plant", 64);
    let mut off = on.clone();
    off.effects.shadows = false;
    let a = uniform(&on, &stage);
    let b = uniform(&off, &stage);
    let e = relative_rmse(&a, &b);
    println!("plant: shadows off vs on, relative RMSE {e:.3}");
    assert!(e > 0.1, "shadows matter on the plant: {e}");
    assert!(
        a.mean_luminance() < 0.9 * b.mean_luminance(),
        "shadows darken"
    );
}

#[test]
fn specular_changes_the_helmet_and_subsurface_changes_the_head() {
    let stage = load_stage("ls156").unwrap();
    let on = small("helmet", 48);
    let mut off = on.clone();
    off.effects.specular = false;
    let (a, b) = (uniform(&on, &stage), uniform(&off, &stage));
    println!(
        "helmet uniform mean luminance: specular {:.4}, none {:.4}",
        a.mean_luminance(),
        b.mean_luminance()
    );
    assert!(a.mean_luminance() > 5.0 * b.mean_luminance());

    let head = small("head", 48);
    let mut flat = head.clone();
    flat.effects.subsurface = false;
    // Side light: wrap lighting brightens the region past the terminator.
    let side = stage
        .dirs
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.x.total_cmp(&b.1.x))
        .unwrap()
        .0;
    let (sa, sb) = (
        olat(&head, &stage).image(side),
        olat(&flat, &stage).image(side),
    );
    let dark = |img: &Image| img.data.iter().filter(|p| p[0] > 0.0).count();
    assert!(
        dark(&sa) > dark(&sb) + 20,
        "wrap lights more pixels: {} vs {}",
        dark(&sa),
        dark(&sb)
    );
}

#[test]
fn interreflection_adds_light_to_the_plant() {
    let stage = load_stage("ls156").unwrap();
    let off = small("plant", 32);
    let mut on = off.clone();
    on.effects.interreflection = true;
    let (a, b) = (uniform(&on, &stage), uniform(&off, &stage));
    assert!(
        a.mean_luminance() > 1.01 * b.mean_luminance(),
        "{} vs {}",
        a.mean_luminance(),
        b.mean_luminance()
    );
    // Deterministic: the bounce pattern is seeded.
    assert_eq!(uniform(&on, &stage), a);
}

#[test]
fn noise_is_seeded_deterministic_and_has_the_stated_statistics() {
    let stage = load_stage("ls156").unwrap();
    let mut scene = small("sphere", 64);
    let clean = uniform(&scene, &stage);
    assert_eq!(
        photograph(&scene, &clean, 3),
        clean,
        "no noise unless listed"
    );
    scene.effects.noise = true;
    scene.noise.seed = 7;
    scene.noise.gain = 1000.0;
    scene.noise.read_sigma = 2.0;
    let a = photograph(&scene, &clean, 3);
    assert_eq!(
        photograph(&scene, &clean, 3),
        a,
        "same seed and frame, same noise"
    );
    assert_ne!(
        photograph(&scene, &clean, 4),
        a,
        "another frame, another stream"
    );
    scene.noise.seed = 8;
    assert_ne!(
        photograph(&scene, &clean, 3),
        a,
        "another seed, another stream"
    );
    // Variance of (noisy - clean) * gain ≈ signal * gain + read² on the lit pixels.
    let (mut z, mut n) = (0.0f64, 0usize);
    for (p, q) in a.data.iter().zip(&clean.data) {
        let s = f64::from(q[1]) * 1000.0;
        if s > 50.0 {
            let d = (f64::from(p[1]) - f64::from(q[1])) * 1000.0;
            z += d * d / (s + 4.0);
            n += 1;
        }
    }
    let ratio = z / n as f64;
    assert!(
        n > 1000 && (ratio - 1.0).abs() < 0.1,
        "normalised variance {ratio} over {n} pixels"
    );
}

#[test]
fn exposure_scales_and_saturates() {
    let stage = load_stage("ls156").unwrap();
    let mut scene = small("sphere", 32);
    let clean = uniform(&scene, &stage);
    scene.effects.exposure = true;
    scene.exposure.ev = 1.0;
    let a = photograph(&scene, &clean, 0);
    for (p, q) in a.data.iter().zip(&clean.data) {
        assert_eq!(p[0], q[0] * 2.0);
    }
    scene.exposure.saturation = Some(0.5);
    assert!(photograph(&scene, &clean, 0)
        .data
        .iter()
        .flatten()
        .all(|v| *v <= 0.5));
}

#[test]
fn motion_moves_the_head_only_when_listed() {
    let stage = load_stage("ls156").unwrap();
    let head = small("head", 32);
    assert!(head.effects.motion && !head.is_static());
    let w = Condition::uniform(&stage).led_powers(&stage);
    let a = Renderer::new(&head, &stage, 0.0).render_weighted(&w);
    let b = Renderer::new(&head, &stage, 0.5).render_weighted(&w);
    assert!(relative_rmse(&b, &a) > 0.02, "the head turned");
    let mut still = head.clone();
    still.effects.motion = false;
    assert!(still.is_static());
    assert_eq!(Renderer::new(&still, &stage, 0.5).render_weighted(&w), a);
}

#[test]
fn olat_of_the_default_scene_is_fast() {
    let stage = load_stage("ls253").unwrap();
    let scene = Scene::default_scene();
    let t = Instant::now();
    let o = Renderer::new(&scene, &stage, 0.0).render_olat();
    let dt = t.elapsed().as_secs_f64();
    println!(
        "head {}x{} x {} LEDs OLAT: {dt:.2} s",
        o.width, o.height, o.leds
    );
    // Generous (2 shared cores, optimised test profile); the benchmark has the precise figure.
    assert!(dt < 20.0, "{dt}");
}

#[test]
fn rays_cast_follow_the_listed_effects() {
    let stage = load_stage("ls156").unwrap();
    let px = 32 * 32;
    let sphere = small("sphere", 32);
    let r = Renderer::new(&sphere, &stage, 0.0);
    let _ = r.render_olat();
    let c = r.ray_counts();
    assert_eq!(
        (c.primary, c.shadow, c.bounce),
        (px, 0, 0),
        "convex sphere: camera rays only"
    );

    let head = small("head", 32);
    let r = Renderer::new(&head, &stage, 0.0);
    let _ = r.render_olat();
    let with = r.ray_counts();
    assert!(with.shadow > px && with.bounce == 0, "{with:?}");
    let mut flat = head.clone();
    flat.effects.shadows = false;
    let r = Renderer::new(&flat, &stage, 0.0);
    let _ = r.render_olat();
    assert_eq!(r.ray_counts().shadow, 0);

    // A one-LED pattern evaluates one LED: at most one shadow ray per pixel.
    let r = Renderer::new(&head, &stage, 0.0);
    let mut w = vec![[0.0f32; 3]; stage.len()];
    w[3] = [1.0; 3];
    let _ = r.render_weighted(&w);
    assert!(r.ray_counts().shadow <= px, "{:?}", r.ray_counts());

    let mut plant = small("plant", 32);
    plant.effects.interreflection = true;
    plant.interreflection.samples = 8;
    let r = Renderer::new(&plant, &stage, 0.0);
    let img = r.render_olat();
    let hit = (0..px as usize)
        .filter(|&p| {
            img.data[p * img.leds..(p + 1) * img.leds]
                .iter()
                .any(|v| *v != [0.0; 3])
        })
        .count();
    let c = r.ray_counts();
    assert!(
        c.bounce >= 8 * hit as u64 && c.bounce <= 8 * px,
        "{c:?} hit {hit}"
    );
}
