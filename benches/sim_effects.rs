//! Cost per effect of the light-stage simulator on the default scene (the head): the OLAT field
//! (every LED, 253-light stage) at 128×128 with no effect, each effect alone, the scene's own list,
//! and one diffuse bounce; plus forming a photograph from the stack and the camera's noise.
//! Run: `cargo bench --bench sim_effects`.

use criterion::{criterion_group, criterion_main, Criterion};
use relume::sim::conditions::Condition;
use relume::sim::render::{photograph, Renderer};
use relume::sim::scene::{Effects, Scene};
use relume::stage::load_stage;
use std::hint::black_box;

fn bench(c: &mut Criterion) {
    let stage = load_stage("ls253").unwrap();
    let mut head = Scene::default_scene();
    head.camera.width = 128;
    head.camera.height = 128;
    let listed = head.effects;
    let none = Effects::default();
    let mut configs: Vec<(&str, Effects)> = vec![("none", none)];
    configs.push((
        "shadows",
        Effects {
            shadows: true,
            ..none
        },
    ));
    configs.push((
        "specular",
        Effects {
            specular: true,
            ..none
        },
    ));
    configs.push((
        "subsurface",
        Effects {
            subsurface: true,
            ..none
        },
    ));
    configs.push((
        "listed(head)",
        Effects {
            motion: false,
            ..listed
        },
    ));
    configs.push((
        "interreflection4",
        Effects {
            interreflection: true,
            shadows: true,
            ..none
        },
    ));
    let mut g = c.benchmark_group("olat_head_128px_253leds");
    g.sample_size(10);
    for (name, e) in configs {
        let mut s = head.clone();
        s.effects = e;
        s.interreflection.samples = 4;
        g.bench_function(name, |b| {
            b.iter(|| black_box(Renderer::new(&s, &stage, 0.0).render_olat()))
        });
    }
    g.finish();

    let olat = Renderer::new(&head, &stage, 0.0).render_olat();
    let w = Condition::uniform(&stage).led_powers(&stage);
    let mut g = c.benchmark_group("photo_head_128px_253leds");
    g.sample_size(20);
    g.bench_function("weighted_sum", |b| b.iter(|| black_box(olat.weighted(&w))));
    let img = olat.weighted(&w);
    let mut noisy = head.clone();
    noisy.effects.noise = true;
    g.bench_function("noise", |b| {
        b.iter(|| black_box(photograph(&noisy, &img, 1)))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
