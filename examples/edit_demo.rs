//! Lighting-edit demo: relights the analytic sphere subject (`relume::sim::analytic`, the
//! simulator's closed-form ground-truth subject) with an SH sky and
//! eleven 12° local lights, then writes before/after PNGs (exposure-scaled, Reinhard tone map,
//! sRGB) for an intensity edit, a widen edit and a narrow edit.
//!
//! `cargo run --release --example edit_demo -- OUTDIR`

use anyhow::{Context, Result};
use glam::DVec3;
use relume::edits::{parse_edit_spec, EditSet, WidthOptions};
use relume::lights::default_lights;
use relume::relight::{relight, BasisPhotos, RelightPlan};
use relume::sim::analytic::SphereSubject;
use std::path::{Path, PathBuf};

fn main() -> Result<()> {
    let out = PathBuf::from(
        std::env::args()
            .nth(1)
            .unwrap_or_else(|| "edit_demo_out".into()),
    );
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let subject = SphereSubject::new(256, 40_000);
    let lights = default_lights(11, 12.0);
    eprintln!("rendering the basis (9 SH + 11 lights) at 256x256 ...");
    let (photos, plan) = subject.capture(2, &lights);
    // A soft bluish sky in SH, a warm key light nearest to the upper right front, dim others.
    let sh = vec![
        [0.35, 0.4, 0.5],
        [0.0; 3],
        [0.2, 0.22, 0.28],
        [0.0; 3],
        [0.0; 3],
        [0.0; 3],
        [0.0; 3],
        [0.0; 3],
        [0.0; 3],
    ];
    let key = relume::edits::LightSel::Nearest(DVec3::new(0.5, 0.5, 0.7)).resolve(&lights)?;
    let mut energies = vec![[0.15, 0.15, 0.15]; lights.len()];
    energies[key] = [2.0, 1.7, 1.3];
    let x = vec![1.0; lights.len() + 1];
    let before = render(&photos, &plan, &sh, &energies, &x);
    let exposure = exposure_for(&before);
    save(&out.join("before.png"), &before, photos.width, exposure)?;
    let key_spec = format!("light={key}");
    for (name, spec) in [
        ("intensity", format!("{key_spec}:scale=0.4")),
        ("widen", format!("{key_spec}:widen=0.6")),
        ("narrow", format!("{key_spec}:exponent=6")),
    ] {
        let edit = parse_edit_spec(&spec)?;
        let set = EditSet::new(vec![edit]);
        let (mut x2, mut e2) = (x.clone(), energies.clone());
        set.apply_to_fit(&lights, &mut x2, &mut e2, true)?;
        let repl = set.apply_width(&photos, &plan, &lights, &WidthOptions::default())?;
        let img = render(&repl.apply(&photos), &plan, &sh, &e2, &x2);
        let path = out.join(format!("after_{name}.png"));
        save(&path, &img, photos.width, exposure)?;
        eprintln!("{spec:32} -> {}", path.display());
    }
    Ok(())
}

fn render(
    photos: &BasisPhotos,
    plan: &RelightPlan,
    sh: &[[f64; 3]],
    e: &[[f64; 3]],
    x: &[f64],
) -> Vec<f32> {
    let coefs = plan.coefficients(sh, e, x, true);
    let mut out = vec![0.0f32; photos.width * photos.height * 3];
    relight(photos, &coefs, &mut out).expect("basis and coefficients match");
    out
}

/// Exposure putting the 99th-percentile luminance at 1.
fn exposure_for(img: &[f32]) -> f32 {
    let mut l: Vec<f32> = img
        .chunks_exact(3)
        .map(|p| 0.2126 * p[0] + 0.7152 * p[1] + 0.0722 * p[2])
        .filter(|v| *v > 0.0)
        .collect();
    l.sort_by(f32::total_cmp);
    l.get(l.len() * 99 / 100)
        .map_or(1.0, |v| 1.0 / v.max(1e-12))
}

fn srgb(v: f32) -> u8 {
    let v = v.clamp(0.0, 1.0);
    let s = if v <= 0.003_130_8 {
        12.92 * v
    } else {
        1.055 * v.powf(1.0 / 2.4) - 0.055
    };
    (s * 255.0 + 0.5) as u8
}

fn save(path: &Path, img: &[f32], size: usize, exposure: f32) -> Result<()> {
    let mut buf = image::RgbImage::new(size as u32, size as u32);
    for (i, p) in buf.pixels_mut().enumerate() {
        for ch in 0..3 {
            let v = img[i * 3 + ch] * exposure;
            p.0[ch] = srgb(v / (1.0 + v) * 2.0);
        }
    }
    buf.save(path)
        .with_context(|| format!("writing {}", path.display()))
}
