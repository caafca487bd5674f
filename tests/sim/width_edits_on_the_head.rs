//! Width edits against the light-stage simulator (branch `sim`): the default scene ("head") on a
//! dense Fibonacci stage, photographed under Gaussian local lights of several widths; narrowing
//! and widening must land closer to the photograph under the target width than the unedited
//! light does. Errors are printed for the notes.

use glam::DVec3;
use relume::edits::*;
use relume::lights::LocalLight;
use relume::relight::{BasisPhotos, Condition, PhotoData, RelightPlan};
use relume::sh;
use relume::sim::render::Renderer;
use relume::sim::scene::Scene;
use relume::sim::stage::Stage;

fn rel_rmse(a: &[f32], truth: &[f32]) -> f64 {
    let num: f64 = a
        .iter()
        .zip(truth)
        .map(|(a, t)| (f64::from(*a) - f64::from(*t)).powi(2))
        .sum();
    let den: f64 = truth.iter().map(|t| f64::from(*t).powi(2)).sum();
    (num / den).sqrt()
}

fn flat(p: &PhotoData) -> Vec<f32> {
    match p {
        PhotoData::F32(v) => v.clone(),
        PhotoData::F16(v) => v.iter().map(|x| x.to_f32()).collect(),
    }
}

#[test]
fn width_edits_against_simulated_head() {
    let mut scene = Scene::default_scene();
    scene.camera.width = 48;
    scene.camera.height = 48;
    let stage = Stage::fibonacci(3000);
    let olat = Renderer::new(&scene, &stage, 0.0).render_olat();
    // Photograph under a pattern: LED j shows p_j over its cell, delivering p_j Ω_j.
    let shoot = |pat: &[f64]| -> Vec<f32> {
        let w: Vec<[f32; 3]> = pat
            .iter()
            .zip(&stage.solid_angles)
            .map(|(p, o)| [(p * o) as f32; 3])
            .collect();
        olat.weighted(&w).data.into_iter().flatten().collect()
    };
    let dir = DVec3::new(0.35, 0.45, 0.82).normalize();
    let lights: Vec<LocalLight> = [24.0, 12.0, 30.0]
        .iter()
        .map(|w| LocalLight::gaussian(dir, *w))
        .collect();
    let mut photos = Vec::new();
    let mut conditions = Vec::new();
    let mut sh_patterns = Vec::new();
    for k in 0..sh::num_coeffs(2) {
        let (pat, sp) = sh::stage_pattern(2, k, &stage.dirs);
        photos.push(PhotoData::F32(shoot(&pat)));
        sh_patterns.push(sp);
        conditions.push(Condition::Sh(k));
    }
    // Stage-discretised power of each light's pattern (what the stage really delivers).
    let mut light_power = Vec::new();
    for (i, l) in lights.iter().enumerate() {
        let pat: Vec<f64> = stage.dirs.iter().map(|d| l.eval(*d)).collect();
        light_power.push(
            pat.iter()
                .zip(&stage.solid_angles)
                .map(|(p, o)| p * o)
                .sum(),
        );
        photos.push(PhotoData::F32(shoot(&pat)));
        conditions.push(Condition::Local(i));
    }
    let photos = BasisPhotos {
        width: 48,
        height: 48,
        photos,
    };
    let plan = RelightPlan {
        conditions,
        sh_patterns,
        light_power,
    };
    let unit = |i: usize, repl: &Replacements| -> Vec<f32> {
        let j = 9 + i;
        let img = repl
            .images
            .iter()
            .find(|(k, _)| *k == j)
            .map_or_else(|| flat(&photos.photos[j]), |(_, p)| flat(p));
        img.iter().map(|v| v / plan.light_power[i] as f32).collect()
    };
    let none = Replacements::default();
    let opts = WidthOptions::default();

    let repl = EditSet::new(vec![Edit::Light {
        light: LightSel::Index(0),
        op: LightOp::Exponent(4.0),
    }])
    .apply_width(&photos, &plan, &lights, &opts)
    .unwrap();
    let (e, b) = (
        rel_rmse(&unit(0, &repl), &unit(1, &none)),
        rel_rmse(&unit(0, &none), &unit(1, &none)),
    );
    println!("sim head, narrow 24°→12° (exponent 4): relative RMSE edited {e:.4} vs unedited baseline {b:.4}");
    assert!(e < b, "narrow: {e} vs {b}");

    let w = widen_for_width(&lights[1], 30.0);
    let repl = EditSet::new(vec![Edit::Light {
        light: LightSel::Index(1),
        op: LightOp::Widen(w),
    }])
    .apply_width(&photos, &plan, &lights, &opts)
    .unwrap();
    let (e, b) = (
        rel_rmse(&unit(1, &repl), &unit(2, &none)),
        rel_rmse(&unit(1, &none), &unit(2, &none)),
    );
    println!("sim head, widen 12°→30° (w = {w:.3}): relative RMSE edited {e:.4} vs unedited baseline {b:.4}");
    assert!(e < b, "widen: {e} vs {b}");
}
