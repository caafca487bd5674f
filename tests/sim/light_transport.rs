//! Physics of the light-stage simulator: linearity of light transport, the white-furnace test, the
//! Ramamoorthi–Hanrahan irradiance formula, and SH-only relighting of a diffuse sphere versus a
//! near-mirror helmet against the 253-light ground truth under the shared real EMs.

use glam::DVec3;
use relume::cli::simulate::{load_env, load_stage};
use relume::envmap::EnvMap;
use relume::sh::{clamped_cosine_band, eval_basis, num_coeffs, project};
use relume::sim::conditions::SetSpec;
use relume::sim::image::{relative_rmse, Image};
use relume::sim::render::ground_truth;
use relume::sim::render::Renderer;
use relume::sim::scene::Scene;
use std::path::PathBuf;

fn sphere_scene(res: usize, albedo: f64, effects: &str) -> Scene {
    let text = format!(
        r#"
name = "test_sphere"
effects = [{effects}]
[camera]
eye = [0.0, 0.0, 4.0]
target = [0.0, 0.0, 0.0]
fov_deg = 30.0
width = {res}
height = {res}
[materials.white]
type = "lambert"
albedo = [{albedo}, {albedo}, {albedo}]
[[objects]]
shape = {{ type = "sphere", radius = 1.0 }}
material = "white"
"#
    );
    Scene::from_toml(&text, std::path::Path::new("<test sphere>"), None).unwrap()
}

/// Unit normals of the sphere at each pixel (None = background), from the renderer's own rays.
fn sphere_normals(r: &Renderer, res: usize) -> Vec<Option<DVec3>> {
    let mut v = Vec::new();
    for y in 0..res {
        for x in 0..res {
            let ray = r.primary_ray(x, y);
            let b = ray.o.dot(ray.d);
            let c = ray.o.length_squared() - 1.0;
            let disc = b * b - c;
            v.push((disc > 0.0).then(|| (ray.o + ray.d * (-b - disc.sqrt())).normalize()));
        }
    }
    v
}

#[test]
fn photograph_under_pattern_equals_pattern_weighted_olat_sum() {
    let mut scene = Scene::load("head").unwrap();
    scene.camera.width = 48;
    scene.camera.height = 48;
    let stage = load_stage("ls156").unwrap();
    let r = Renderer::new(&scene, &stage, 0.0);
    assert!(r.flags().shadow_rays && r.flags().specular && r.flags().subsurface);
    let olat = r.render_olat();
    let set = SetSpec::load("9+11").unwrap().build(&stage);
    for c in [&set.conditions[5], &set.conditions[12]] {
        let w = c.led_powers(&stage);
        let direct = r.render_weighted(&w);
        let summed = olat.weighted(&w);
        // Independent accumulation: sum the OLAT images one by one in f64.
        let mut manual = vec![[0.0f64; 3]; 48 * 48];
        for (j, wj) in w.iter().enumerate() {
            let img = olat.image(j);
            for (m, p) in manual.iter_mut().zip(&img.data) {
                for k in 0..3 {
                    m[k] += f64::from(wj[k]) * f64::from(p[k]);
                }
            }
        }
        let peak = summed.data.iter().flatten().fold(0.0f32, |a, &b| a.max(b));
        assert!(peak > 0.01, "pattern lights the head");
        for ((a, b), m) in direct.data.iter().zip(&summed.data).zip(&manual) {
            for k in 0..3 {
                assert!(
                    (a[k] - b[k]).abs() <= 1e-5 * peak,
                    "direct {a:?} vs sum {b:?}"
                );
                assert!((f64::from(b[k]) - m[k]).abs() <= 1e-5 * f64::from(peak));
            }
        }
    }
}

#[test]
fn white_lambert_sphere_under_uniform_radiance_has_radiance_l() {
    let res = 64;
    let scene = sphere_scene(res, 1.0, "");
    let stage = load_stage("ls253").unwrap();
    let r = Renderer::new(&scene, &stage, 0.0);
    let olat = r.render_olat();
    let l = 2.5f32;
    let w: Vec<[f32; 3]> = stage
        .solid_angles
        .iter()
        .map(|o| [l * *o as f32; 3])
        .collect();
    let img = olat.weighted(&w);
    let normals = sphere_normals(&r, res);
    let (mut max_err, mut sum_err, mut n) = (0.0f64, 0.0f64, 0);
    for (p, nrm) in img.data.iter().zip(&normals) {
        if nrm.is_some() {
            let e = (f64::from(p[0]) / f64::from(l) - 1.0).abs();
            max_err = max_err.max(e);
            sum_err += e;
            n += 1;
        } else {
            assert_eq!(*p, [0.0; 3], "background is black");
        }
    }
    let mean = sum_err / f64::from(n);
    println!("white furnace, 253 LEDs: mean rel error {mean:.5}, max {max_err:.5}");
    // The LED discretisation of the clamped cosine: a cell straddling the horizon counts wholly or
    // not at all.
    assert!(mean < 0.002 && max_err < 0.008, "mean {mean} max {max_err}");
}

#[test]
fn lambert_sphere_under_order2_sh_em_matches_ramamoorthi_hanrahan() {
    let res = 64;
    let albedo = 0.7;
    let scene = sphere_scene(res, albedo, "\"shadows\"");
    let stage = load_stage("ls253").unwrap();
    // An order-2 SH radiance function, positive everywhere, different per channel.
    let coeffs: Vec<[f64; 3]> = vec![
        [8.0, 7.0, 6.0],
        [0.5, -0.3, 0.2],
        [0.8, 0.9, 0.4],
        [-0.4, 0.2, 0.6],
        [0.2, 0.1, -0.3],
        [-0.3, 0.25, 0.1],
        [0.35, -0.2, 0.3],
        [0.1, 0.3, -0.2],
        [-0.25, 0.15, 0.2],
    ];
    let eval = |d: DVec3| {
        let mut y = vec![0.0; 9];
        eval_basis(2, d, &mut y);
        let mut c = [0.0f64; 3];
        for (i, yi) in y.iter().enumerate() {
            for k in 0..3 {
                c[k] += coeffs[i][k] * yi;
            }
        }
        c
    };
    let env = EnvMap::from_fn(512, 256, |d| {
        let c = eval(d);
        assert!(c.iter().all(|v| *v > 0.0));
        [c[0] as f32, c[1] as f32, c[2] as f32]
    });
    let r = Renderer::new(&scene, &stage, 0.0);
    let gt = ground_truth(&stage, &r.render_olat(), &env);
    let normals = sphere_normals(&r, res);
    let (mut max_err, mut sum_err, mut n) = (0.0f64, 0.0f64, 0);
    for (p, nrm) in gt.data.iter().zip(&normals) {
        let Some(nv) = nrm else { continue };
        let mut y = vec![0.0; 9];
        eval_basis(2, *nv, &mut y);
        for k in 0..3 {
            let mut e = 0.0;
            for (i, yi) in y.iter().enumerate() {
                let l = (i as f64).sqrt().floor() as usize;
                e += clamped_cosine_band(l) * coeffs[i][k] * yi;
            }
            let want = albedo / std::f64::consts::PI * e;
            let rel = (f64::from(p[k]) - want).abs() / want;
            max_err = max_err.max(rel);
            sum_err += rel;
            n += 1;
        }
    }
    let mean = sum_err / f64::from(n);
    println!("RH irradiance vs 253-LED ground truth: mean rel error {mean:.5}, max {max_err:.5}");
    assert!(mean < 0.002 && max_err < 0.008, "mean {mean} max {max_err}");
}

/// The diffuse sphere's SH-only error in closed form, per map: (the stage's model, the continuous
/// Ramamoorthi–Hanrahan truncation error), over the sphere's normals as the camera sees them.
///
/// On the stage, the ground truth's irradiance at normal n is E(n) = Σ_j P_j max(0, n·d_j), with
/// P_j the EM integrated over LED j's cell, and the SH-only relight's is
/// E₂(n) = Σ_j L₂(d_j) Ω_j max(0, n·d_j), with L₂ the order-2 projection of the map (the SH
/// photographs are the OLAT images weighted by Y_k(d_j) Ω_j). Albedo and 1/π cancel in the ratio.
/// The continuous version replaces the LEDs by the map's own pixels and the clamped cosine of E₂ by
/// its order-2 truncation K₂(μ) = Σ_{l≤2} Â_l (2l+1)/(4π) P_l(μ).
fn sh_only_error_closed_form(
    stage: &relume::sim::stage::Stage,
    env: &EnvMap,
    normals: &[Option<DVec3>],
) -> (f64, f64) {
    let c = project(env, 2);
    let l2 = |d: DVec3| {
        let mut y = vec![0.0; 9];
        eval_basis(2, d, &mut y);
        let mut v = [0.0f64; 3];
        for (k, yk) in y.iter().enumerate() {
            for ch in 0..3 {
                v[ch] += c[k][ch] * yk;
            }
        }
        v
    };
    let p = stage.integrate_env(env);
    let leds: Vec<(DVec3, [f64; 3], [f64; 3])> = stage
        .dirs
        .iter()
        .zip(&p)
        .zip(&stage.solid_angles)
        .map(|((d, pj), o)| (*d, *pj, l2(*d).map(|v| v * o)))
        .collect();
    let coarse = env.downsample(128, 64);
    let (w, h) = (coarse.width(), coarse.height());
    let pixels: Vec<(DVec3, [f64; 3])> = (0..h)
        .flat_map(|r| (0..w).map(move |c| (r, c)))
        .map(|(r, c)| {
            let o = coarse.solid_angle(r);
            (
                relume::envmap::pixel_dir(w, h, r, c),
                coarse.get(r, c).map(|v| f64::from(v) * o),
            )
        })
        .collect();
    let pi = std::f64::consts::PI;
    let a = [pi, 2.0 * pi / 3.0, pi / 4.0];
    let k2 = |mu: f64| {
        let p = [1.0, mu, 0.5 * (3.0 * mu * mu - 1.0)];
        (0..3)
            .map(|l| a[l] * (2 * l + 1) as f64 / (4.0 * pi) * p[l])
            .sum::<f64>()
    };
    let (mut num, mut den, mut cnum, mut cden) = (0.0, 0.0, 0.0, 0.0);
    for n in normals.iter().flatten() {
        let (mut e, mut e2, mut ce, mut ce2) = ([0.0; 3], [0.0; 3], [0.0; 3], [0.0; 3]);
        for (d, pj, qj) in &leds {
            let cos = n.dot(*d).max(0.0);
            for ch in 0..3 {
                e[ch] += pj[ch] * cos;
                e2[ch] += qj[ch] * cos;
            }
        }
        for (d, l) in &pixels {
            let mu = n.dot(*d);
            for ch in 0..3 {
                ce[ch] += l[ch] * mu.max(0.0);
                ce2[ch] += l[ch] * k2(mu);
            }
        }
        for ch in 0..3 {
            num += (e2[ch] - e[ch]).powi(2);
            den += e[ch] * e[ch];
            cnum += (ce2[ch] - ce[ch]).powi(2);
            cden += ce[ch] * ce[ch];
        }
    }
    ((num / den).sqrt(), (cnum / cden).sqrt())
}

fn envmap_paths() -> Vec<PathBuf> {
    let here = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    // The repository's copies of the shared maps (provenance in tests/data/envmaps/README.md): a
    // fresh clone has only the repository, no ../shared. `forest_dwab.exr` is the same map as
    // `forest.exr` in another codec, so it is left out: the five distinct shared maps.
    let dir = here.join("tests/data/envmaps/valid");
    let mut v: Vec<PathBuf> = std::fs::read_dir(&dir)
        .map(|it| {
            it.filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.extension().is_some_and(|x| x == "exr"))
                .filter(|p| !p.to_string_lossy().ends_with("_dwab.exr"))
                .collect()
        })
        .unwrap_or_default();
    assert!(!v.is_empty(), "no EMs found in tests/data/envmaps/valid");
    v.sort();
    v
}

/// SH-only relighting of `scene` under `env` with order 2 versus the ground truth: relative RMSE.
fn sh_only_error(scene: &Scene, env: &EnvMap) -> f64 {
    let stage = load_stage("ls253").unwrap();
    let olat = Renderer::new(scene, &stage, 0.0).render_olat();
    let set = SetSpec::load("sh2").unwrap().build(&stage);
    // The Y_00 pattern (condition 0) is all-on: the uniform-light photograph.
    let uni = olat.weighted(&set.conditions[0].led_powers(&stage));
    let c = project(env, 2);
    assert_eq!(c.len(), num_coeffs(2));
    let mut relit = Image::black(olat.width, olat.height);
    for (k, cond) in set
        .conditions
        .iter()
        .filter(|c| c.stage_pattern().is_some())
        .enumerate()
    {
        let sp = cond.stage_pattern().unwrap();
        let photo = olat.weighted(&cond.led_powers(&stage));
        // photo(Y_k) = scale * photo(pattern) + offset * photo(uniform)
        let s = [
            (c[k][0] * sp.scale) as f32,
            (c[k][1] * sp.scale) as f32,
            (c[k][2] * sp.scale) as f32,
        ];
        let o = [
            (c[k][0] * sp.offset) as f32,
            (c[k][1] * sp.offset) as f32,
            (c[k][2] * sp.offset) as f32,
        ];
        relit.add_scaled(&photo, s);
        relit.add_scaled(&uni, o);
    }
    relative_rmse(&relit, &ground_truth(&stage, &olat, env))
}

/// The SH-only relight of a diffuse sphere (64×64, 253 LEDs, EMs at 256×128) equals its closed
/// form on the stage (`sh_only_error_closed_form`): forest 0.035, interior 0.048, city 0.072,
/// studio 0.100, sunrise 0.331. That error is the order-2 truncation of the clamped cosine (the
/// continuous Ramamoorthi–Hanrahan figure, printed beside it: sunrise's low sun puts its ringing on
/// the sphere's dark side) plus the stage's 253 cells. A near-mirror helmet is far worse.
#[test]
fn order2_sh_relights_a_diffuse_sphere_to_its_closed_form_error_but_not_a_mirror() {
    let mut sphere = Scene::load("sphere").unwrap();
    let mut helmet = Scene::load("helmet").unwrap();
    for s in [&mut sphere, &mut helmet] {
        s.camera.width = 64;
        s.camera.height = 64;
    }
    let stage = load_stage("ls253").unwrap();
    let normals = sphere_normals(&Renderer::new(&sphere, &stage, 0.0), 64);
    for p in envmap_paths() {
        let name = p.file_stem().unwrap().to_string_lossy().to_string();
        let env = load_env(&p).unwrap().downsample(256, 128);
        let es = sh_only_error(&sphere, &env);
        let eh = sh_only_error(&helmet, &env);
        let (model, cf) = sh_only_error_closed_form(&stage, &env, &normals);
        println!("{name}: SH order 2 relative RMSE: diffuse sphere {es:.4} (closed form on the stage {model:.4}, continuous RH truncation {cf:.4}), helmet {eh:.4}");
        // The simulator against the closed form of the same stage: the renderer shades each pixel
        // at its centre normal too, in f32, so they agree to f32 accumulation over 253 LEDs
        // (253 · 2^-24 ≈ 2e-5 relative per pixel), far inside 1e-3.
        assert!(
            (es - model).abs() <= 1e-3 * model.max(1e-3),
            "{name}: diffuse sphere {es} vs closed form {model}"
        );

        assert!(
            eh > 0.5 && eh > 2.5 * es,
            "{name}: near mirror {eh} vs diffuse {es}"
        );
    }
}
