//! Lighting edits (paper §4): identities, linearity, width edits against ground truth on
//! an analytic subject, numerical guards, spec strings, TOML tables, edit files and keyframes.

use glam::DVec3;
use relume::edits::*;
use relume::lights::{default_lights, LocalLight};
use relume::relight::{relight, BasisPhotos, PhotoData, RelightPlan};
use relume::sim::analytic::SphereSubject;
use std::path::Path;
use std::sync::OnceLock;

/// Shared ground-truth scene: order-2 SH basis plus three lights along one direction, 24°, 12°
/// and 30° wide (light 0 narrowed ×4 should look like light 1; light 1 widened like light 2).
struct Scene {
    lights: Vec<LocalLight>,
    photos: BasisPhotos,
    plan: RelightPlan,
}

fn light_dir() -> DVec3 {
    DVec3::new(0.35, 0.45, 0.82).normalize()
}

fn scene() -> &'static Scene {
    static S: OnceLock<Scene> = OnceLock::new();
    S.get_or_init(|| {
        let subject = SphereSubject::new(40, 40_000);
        let mut lights: Vec<LocalLight> = [24.0, 12.0, 30.0]
            .iter()
            .map(|w| LocalLight::gaussian(light_dir(), *w))
            .collect();
        for (i, l) in lights.iter_mut().enumerate() {
            l.name = Some(format!("L{i}"));
        }
        let (photos, plan) = subject.capture(2, &lights);
        Scene {
            lights,
            photos,
            plan,
        }
    })
}

fn photo(p: &PhotoData) -> Vec<f32> {
    match p {
        PhotoData::F32(v) => v.clone(),
        PhotoData::F16(v) => v.iter().map(|x| x.to_f32()).collect(),
    }
}

/// Relights with SH coefficients of a soft sky, unit energies and the given fit.
fn relit(photos: &BasisPhotos, plan: &RelightPlan, x: &[f64], energies: &[[f64; 3]]) -> Vec<f32> {
    let sh = vec![
        [0.6, 0.6, 0.7],
        [0.1, 0.1, 0.1],
        [0.3, 0.3, 0.35],
        [0.05, 0.05, 0.05],
        [0.0; 3],
        [0.0; 3],
        [0.02; 3],
        [0.0; 3],
        [0.0; 3],
    ];
    let coefs = plan.coefficients(&sh, energies, x, true);
    let mut out = vec![0.0f32; photos.width * photos.height * 3];
    relight(photos, &coefs, &mut out).unwrap();
    out
}

fn rel_rmse(a: &[f32], truth: &[f32]) -> f64 {
    let num: f64 = a
        .iter()
        .zip(truth)
        .map(|(a, t)| (f64::from(*a) - f64::from(*t)).powi(2))
        .sum();
    let den: f64 = truth.iter().map(|t| f64::from(*t).powi(2)).sum();
    (num / den).sqrt()
}

fn local_index(plan: &RelightPlan, i: usize) -> usize {
    plan.conditions
        .iter()
        .position(|c| *c == relume::relight::Condition::Local(i))
        .unwrap()
}

/// The per-unit-power image of light `i` (`L_i / P_i`), optionally with replacements.
fn unit_image(s: &Scene, i: usize, repl: &Replacements) -> Vec<f32> {
    let j = local_index(&s.plan, i);
    let img = repl
        .images
        .iter()
        .find(|(k, _)| *k == j)
        .map_or_else(|| photo(&s.photos.photos[j]), |(_, p)| photo(p));
    let p = s.plan.light_power[i] as f32;
    img.iter().map(|v| v / p).collect()
}

fn light(i: usize, op: LightOp) -> Edit {
    Edit::Light {
        light: LightSel::Index(i),
        op,
    }
}

#[test]
fn identity_edits_reproduce_unedited_image_bit_for_bit() {
    let s = scene();
    let x = vec![1.0, 0.7, 1.3, 0.9];
    let e = vec![[1.0, 0.9, 0.8], [0.5, 0.5, 0.5], [0.2, 0.3, 0.4]];
    let base = relit(&s.photos, &s.plan, &x, &e);
    let set = EditSet::new(vec![
        light(0, LightOp::Exponent(1.0)),
        light(1, LightOp::Widen(0.0)),
        light(2, LightOp::Scale(1.0)),
        Edit::ShScale(1.0),
    ]);
    let repl = set
        .apply_width(&s.photos, &s.plan, &s.lights, &WidthOptions::default())
        .unwrap();
    assert!(repl.is_empty(), "identities must not replace photographs");
    let (mut x2, mut e2) = (x.clone(), e.clone());
    set.apply_to_fit(&s.lights, &mut x2, &mut e2, true).unwrap();
    assert_eq!(x2, x);
    assert_eq!(e2, e);
    let edited = relit(&repl.apply(&s.photos), &s.plan, &x2, &e2);
    assert!(base
        .iter()
        .zip(&edited)
        .all(|(a, b)| a.to_bits() == b.to_bits()));
}

#[test]
fn intensity_edits_are_linear_and_remove_equals_scale_zero() {
    let s = scene();
    let x = vec![1.0, 0.7, 1.3, 0.9];
    let e = vec![[1.0, 0.9, 0.8], [0.5, 0.5, 0.5], [0.2, 0.3, 0.4]];
    let img = |set: EditSet| {
        let (mut x2, mut e2) = (x.clone(), e.clone());
        set.apply_to_fit(&s.lights, &mut x2, &mut e2, true).unwrap();
        relit(&s.photos, &s.plan, &x2, &e2)
    };
    let one = img(EditSet::default());
    let zero = img(EditSet::new(vec![light(1, LightOp::Scale(0.0))]));
    let removed = img(EditSet::new(vec![Edit::Light {
        light: LightSel::Name("L1".into()),
        op: LightOp::Remove,
    }]));
    assert!(
        zero.iter()
            .zip(&removed)
            .all(|(a, b)| a.to_bits() == b.to_bits()),
        "remove == scale 0"
    );
    let peak = one.iter().copied().fold(0.0f32, f32::max);
    for a in [0.25, 2.0, 3.5] {
        let scaled = img(EditSet::new(vec![light(1, LightOp::Scale(a))]));
        for k in 0..one.len() {
            let want = zero[k] + a as f32 * (one[k] - zero[k]);
            assert!(
                (scaled[k] - want).abs() <= 1e-5 * peak,
                "scale {a}, sample {k}: {} vs {want}",
                scaled[k]
            );
        }
    }
    // Tint scales channels independently; `add` on the effective energy; sh:scale on x[0].
    let (mut x2, mut e2) = (x.clone(), e.clone());
    EditSet::new(vec![
        light(0, LightOp::Tint([1.0, 0.5, 0.0])),
        light(2, LightOp::Add([0.09, 0.0, -1.0])),
        Edit::ShScale(1.5),
    ])
    .apply_to_fit(&s.lights, &mut x2, &mut e2, true)
    .unwrap();
    assert_eq!(e2[0], [1.0, 0.45, 0.0]);
    assert!((x2[3] * e2[2][0] - (0.9 * 0.2 + 0.09)).abs() < 1e-12);
    assert_eq!(e2[2][2], 0.0, "add clamps the energy at zero");
    assert_eq!(x2[0], 1.5);
}

#[test]
fn zero_energy_lights_are_well_defined() {
    let lights = default_lights(3, 12.0);
    let mut x = vec![1.0, 0.0, 1.0, 1.0];
    let mut e = vec![[0.0; 3], [0.0; 3], [1.0; 3]];
    EditSet::new(vec![
        light(0, LightOp::Scale(5.0)),
        light(1, LightOp::Tint([2.0, 2.0, 2.0])),
    ])
    .apply_to_fit(&lights, &mut x, &mut e, true)
    .unwrap();
    assert_eq!(e[0], [0.0; 3]);
    assert_eq!(e[1], [0.0; 3]);
    // Weight 0 and energy 0: add gives it weight 1 and the added energy.
    EditSet::new(vec![light(0, LightOp::Add([0.1, 0.2, 0.3]))])
        .apply_to_fit(&lights, &mut x, &mut e, true)
        .unwrap();
    assert_eq!(x[1], 1.0);
    assert_eq!(e[0], [0.1, 0.2, 0.3]);
    assert!(x.iter().chain(e.iter().flatten()).all(|v| v.is_finite()));
    // Width edits of a zero-energy light: replacement computed, contribution still zero.
    let s = scene();
    let repl = EditSet::new(vec![light(1, LightOp::Exponent(3.0))])
        .apply_width(&s.photos, &s.plan, &s.lights, &WidthOptions::default())
        .unwrap();
    let x = vec![1.0, 1.0, 1.0, 1.0];
    let e = vec![[1.0; 3], [0.0; 3], [1.0; 3]];
    let a = relit(&s.photos, &s.plan, &x, &e);
    let b = relit(&repl.apply(&s.photos), &s.plan, &x, &e);
    assert!(a.iter().zip(&b).all(|(a, b)| a.to_bits() == b.to_bits()));
}

#[test]
fn selection_by_index_name_and_direction() {
    let lights = default_lights(11, 12.0);
    for (i, l) in lights.iter().enumerate() {
        assert_eq!(LightSel::Nearest(l.dir * 3.0).resolve(&lights).unwrap(), i);
        assert_eq!(LightSel::Name(format!("L{i}")).resolve(&lights).unwrap(), i);
    }
    let e = LightSel::Name("key".into())
        .resolve(&lights)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("key") && e.contains("L0") && e.contains("L10"),
        "{e}"
    );
    let e = LightSel::Index(11)
        .resolve(&lights)
        .unwrap_err()
        .to_string();
    assert!(e.contains("11") && e.contains("0..11"), "{e}");
    assert!(matches!(
        LightSel::Nearest(DVec3::Y).resolve(&[]),
        Err(EditError::NoLights)
    ));
}

#[test]
fn narrowing_approaches_a_narrower_gaussian() {
    let s = scene();
    let g = exponent_for_width(24.0, 12.0);
    assert!((g - 4.0).abs() < 1e-12);
    let truth = unit_image(s, 1, &Replacements::default());
    let base = unit_image(s, 0, &Replacements::default());
    let e_base = rel_rmse(&base, &truth);
    let mut results = Vec::new();
    for model in [NarrowModel::LowFrequencySplit, NarrowModel::Ratio] {
        let opts = WidthOptions {
            narrow: model,
            ..WidthOptions::default()
        };
        let repl = EditSet::new(vec![light(0, LightOp::Exponent(g))])
            .apply_width(&s.photos, &s.plan, &s.lights, &opts)
            .unwrap();
        let edited = unit_image(s, 0, &repl);
        let e = rel_rmse(&edited, &truth);
        let sum = |v: &[f32]| v.iter().map(|x| f64::from(*x)).sum::<f64>();
        println!(
            "narrow 24°→12° (exponent 4), {model:?}: relative RMSE edited {e:.4} vs unedited baseline {e_base:.4}; image energy edited/truth {:.3}",
            sum(&edited) / sum(&truth)
        );
        results.push(e);
    }
    assert!(
        results[0] < e_base,
        "default narrow model must beat the unedited baseline: {} vs {e_base}",
        results[0]
    );
    // The paper's ratio model also moves toward the narrower light (it is an approximation of
    // it, so it must at least beat doing nothing) ...
    assert!(
        results[1] < e_base,
        "the paper's ratio model must beat the unedited baseline: {} vs {e_base}",
        results[1]
    );
    // ... and the default is the default because it is the closer of the two.
    assert!(
        results[0] < results[1],
        "the default (low-frequency split) must beat the ratio model: {} vs {}",
        results[0],
        results[1]
    );
}

#[test]
fn widening_approaches_a_wider_gaussian() {
    let s = scene();
    let w = widen_for_width(&s.lights[1], 30.0);
    assert!(w > 0.0 && w < 1.0, "{w}");
    let truth = unit_image(s, 2, &Replacements::default());
    let base = unit_image(s, 1, &Replacements::default());
    let repl = EditSet::new(vec![light(1, LightOp::Widen(w))])
        .apply_width(&s.photos, &s.plan, &s.lights, &WidthOptions::default())
        .unwrap();
    let edited = unit_image(s, 1, &repl);
    let (e, e_base) = (rel_rmse(&edited, &truth), rel_rmse(&base, &truth));
    let sum = |v: &[f32]| v.iter().map(|x| f64::from(*x)).sum::<f64>();
    println!(
        "widen 12°→30° (w = {w:.3}): relative RMSE edited {e:.4} vs unedited baseline {e_base:.4}; image energy edited/truth {:.3}",
        sum(&edited) / sum(&truth)
    );
    assert!(
        e < e_base,
        "widen must beat the unedited baseline: {e} vs {e_base}"
    );
}

#[test]
fn extreme_settings_stay_finite() {
    let s = scene();
    for dark in [DarkPixels::KeepUnedited, DarkPixels::Black] {
        for narrow in [NarrowModel::LowFrequencySplit, NarrowModel::Ratio] {
            let opts = WidthOptions {
                dark,
                narrow,
                ..WidthOptions::default()
            };
            let set = EditSet::new(vec![
                light(0, LightOp::Exponent(50.0)),
                light(1, LightOp::Widen(1.0)),
                light(2, LightOp::Exponent(1.0e6)),
            ]);
            let repl = set
                .apply_width(&s.photos, &s.plan, &s.lights, &opts)
                .unwrap();
            assert_eq!(repl.images.len(), 3);
            let img = relit(
                &repl.apply(&s.photos),
                &s.plan,
                &[1.0, 4.0, 4.0, 4.0],
                &[[1.0; 3]; 3],
            );
            assert!(img.iter().all(|v| v.is_finite() && *v >= 0.0));
            // All-zero photographs (a uniform photograph of zeros): every pixel is dark.
            let zeros = BasisPhotos {
                width: s.photos.width,
                height: s.photos.height,
                photos: s
                    .photos
                    .photos
                    .iter()
                    .map(|p| PhotoData::F32(vec![0.0; p.len()]))
                    .collect(),
            };
            let repl = set.apply_width(&zeros, &s.plan, &s.lights, &opts).unwrap();
            for (_, p) in &repl.images {
                assert!(photo(p).iter().all(|v| *v == 0.0));
            }
        }
    }
}

#[test]
fn dark_pixel_policy_keeps_or_blacks_out() {
    let s = scene();
    // Zero U at one lit pixel (the centre of the sphere) so its ratio is undefined.
    let mut photos = s.photos.clone();
    let centre = (s.photos.height / 2 * s.photos.width + s.photos.width / 2) * 3;
    if let PhotoData::F32(u) = &mut photos.photos[0] {
        u[centre..centre + 3].fill(0.0);
    }
    let j = local_index(&s.plan, 0);
    let lv = photo(&photos.photos[j]);
    assert!(lv[centre] > 0.0);
    for (dark, want) in [
        (DarkPixels::KeepUnedited, lv[centre]),
        (DarkPixels::Black, 0.0),
    ] {
        for op in [LightOp::Exponent(4.0), LightOp::Widen(0.5)] {
            let opts = WidthOptions {
                dark,
                ..WidthOptions::default()
            };
            let repl = EditSet::new(vec![light(0, op)])
                .apply_width(&photos, &s.plan, &s.lights, &opts)
                .unwrap();
            let img = photo(&repl.images[0].1);
            assert_eq!(img[centre], want, "{dark:?} {op:?}");
        }
    }
}

#[test]
fn width_edits_refuse_conflicts_and_point_lights() {
    let s = scene();
    let e = EditSet::new(vec![
        light(0, LightOp::Widen(0.3)),
        Edit::Light {
            light: LightSel::Name("L0".into()),
            op: LightOp::Exponent(2.0),
        },
    ])
    .apply_width(&s.photos, &s.plan, &s.lights, &WidthOptions::default())
    .unwrap_err();
    assert!(matches!(e, EditError::ConflictingWidth { light: 0 }), "{e}");
    let mut lights = s.lights.clone();
    lights[0] = LocalLight::point(light_dir());
    let e = EditSet::new(vec![light(0, LightOp::Exponent(2.0))])
        .apply_width(&s.photos, &s.plan, &lights, &WidthOptions::default())
        .unwrap_err();
    assert!(matches!(e, EditError::PointLight { light: 0 }), "{e}");
}

#[test]
fn spec_parser_accepts_the_grammar() {
    let cases: Vec<(&str, Edit)> = vec![
        (
            "light=L3:scale=0.5",
            Edit::Light {
                light: LightSel::Name("L3".into()),
                op: LightOp::Scale(0.5),
            },
        ),
        (
            "light=2:tint=1,0.8,0.6",
            light(2, LightOp::Tint([1.0, 0.8, 0.6])),
        ),
        (
            "light=dir:0,1,0:widen=0.4",
            Edit::Light {
                light: LightSel::Nearest(DVec3::Y),
                op: LightOp::Widen(0.4),
            },
        ),
        (
            "light=L1:exponent=4",
            Edit::Light {
                light: LightSel::Name("L1".into()),
                op: LightOp::Exponent(4.0),
            },
        ),
        ("light=4:remove", light(4, LightOp::Remove)),
        (
            "light=2:add=0.1,0.1,0.1",
            light(2, LightOp::Add([0.1, 0.1, 0.1])),
        ),
        ("sh:scale=1.2", Edit::ShScale(1.2)),
        (
            " light = key : scale = 2 ",
            Edit::Light {
                light: LightSel::Name("key".into()),
                op: LightOp::Scale(2.0),
            },
        ),
    ];
    for (spec, want) in cases {
        let got = parse_edit_spec(spec).unwrap_or_else(|e| panic!("{spec}: {e}"));
        assert_eq!(got, want, "{spec}");
        // Display prints a spec that parses back to the same edit.
        assert_eq!(parse_edit_spec(&got.to_string()).unwrap(), got);
    }
}

#[test]
fn spec_parser_errors_name_the_token_and_allowed_values() {
    let cases = [
        ("light=L3:scal=0.5", "scal=0.5", "allowed: scale=A"),
        ("light=L3:scale=abc", "scale=abc", "not a finite number"),
        ("light=L3:scale=-1", "scale=-1", ">= 0"),
        ("light=2:tint=1,0.8", "tint=1,0.8", "three comma-separated"),
        ("light=dir:0,1:widen=0.4", "0,1", "three comma-separated"),
        ("light=dir:0,0,0:widen=0.4", "0,0,0", "non-zero"),
        ("light=1:widen=1.5", "widen=1.5", "[0, 1]"),
        ("light=1:exponent=0.5", "exponent=0.5", ">= 1"),
        ("light=1:remove=3", "remove=3", "takes no value"),
        ("light=1", "light=1", "missing operation"),
        ("lamp=1:scale=2", "lamp=1", "light=SELECTOR"),
        ("sh:tint=1,1,1", "tint=1,1,1", "scale=S"),
        (
            "light=1:scale=2:widen=0.1",
            "widen=0.1",
            "one operation per spec",
        ),
        ("light=:scale=2", "light=", "empty light selector"),
    ];
    for (spec, token, hint) in cases {
        let e = parse_edit_spec(spec).expect_err(spec).to_string();
        assert!(
            e.contains(&format!("`{token}`")) && e.contains(hint),
            "{spec}: {e}"
        );
    }
}

#[test]
fn toml_tables_parse_and_unknown_keys_are_rejected_with_location() {
    let text = "[[edits]]\nlight = \"L3\"\nscale = 0.5\n\n[[edits]]\ndir = [0.0, 1.0, 0.0]\nwiden = 0.4\n\n[[edits]]\nsh = true\nscale = 1.2\n";
    let f = EditFile::parse(text, Path::new("run.toml")).unwrap();
    assert_eq!(
        f.edit_set().edits,
        vec![
            Edit::Light {
                light: LightSel::Name("L3".into()),
                op: LightOp::Scale(0.5)
            },
            Edit::Light {
                light: LightSel::Nearest(DVec3::Y),
                op: LightOp::Widen(0.4)
            },
            Edit::ShScale(1.2),
        ]
    );
    let bad = "[[edits]]\nlight = \"L3\"\nscael = 0.5\n";
    let e = EditFile::parse(bad, Path::new("run.toml"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("run.toml") && e.contains("scael") && e.contains("line 3"),
        "{e}"
    );
    let two = "[[edits]]\nlight = \"L3\"\nscale = 0.5\nwiden = 0.1\n";
    let e = EditFile::parse(two, Path::new("run.toml"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("run.toml") && e.contains("edit 0") && e.contains("exactly one operation"),
        "{e}"
    );
    let none = "[[edits]]\nscale = 0.5\n";
    let e = EditFile::parse(none, Path::new("run.toml"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("exactly one target"), "{e}");
}

#[test]
fn shipped_edit_configs_parse() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/edits");
    let mut n = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let p = entry.unwrap().path();
        if p.extension().is_some_and(|e| e == "toml") {
            EditFile::load(&p).unwrap_or_else(|e| panic!("{e}"));
            n += 1;
        }
    }
    assert!(n > 0);
}

#[test]
fn edit_file_round_trips() {
    let f = EditFile {
        edits: vec![
            KeyedEdit {
                t: None,
                edit: Edit::ShScale(0.8),
            },
            KeyedEdit {
                t: Some(0.0),
                edit: light(3, LightOp::Tint([1.0, 0.8, 0.6])),
            },
            KeyedEdit {
                t: Some(1.25),
                edit: Edit::Light {
                    light: LightSel::Name("L2".into()),
                    op: LightOp::Remove,
                },
            },
            KeyedEdit {
                t: Some(2.0),
                edit: Edit::Light {
                    light: LightSel::Nearest(DVec3::new(0.1, 0.7, -0.3)),
                    op: LightOp::Widen(0.1 + 0.2),
                },
            },
            KeyedEdit {
                t: None,
                edit: light(0, LightOp::Add([0.1, 1e-9, 3.0])),
            },
            KeyedEdit {
                t: None,
                edit: light(1, LightOp::Exponent(4.0 / 3.0)),
            },
        ],
    };
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("edits.toml");
    f.save(&path).unwrap();
    let back = EditFile::load(&path).unwrap();
    assert_eq!(back, f, "{}", f.to_toml());
}

#[test]
fn keyframes_interpolate_linearly_and_hold_outside() {
    let sel = || LightSel::Name("L1".into());
    let track = EditTrack::new(vec![
        (
            1.0,
            Edit::Light {
                light: sel(),
                op: LightOp::Scale(1.0),
            },
        ),
        (
            3.0,
            Edit::Light {
                light: sel(),
                op: LightOp::Remove,
            },
        ),
        (0.0, Edit::ShScale(1.0)),
        (2.0, Edit::ShScale(2.0)),
        (0.0, light(0, LightOp::Tint([1.0, 1.0, 1.0]))),
        (4.0, light(0, LightOp::Tint([1.0, 0.5, 0.0]))),
        (0.0, light(2, LightOp::Exponent(1.0))),
        (2.0, light(2, LightOp::Exponent(4.0))),
    ]);
    let at = |t: f64| track.at(t).edits;
    assert_eq!(
        at(0.0)[0],
        Edit::Light {
            light: sel(),
            op: LightOp::Scale(1.0)
        },
        "held before the first key"
    );
    assert_eq!(
        at(2.0)[0],
        Edit::Light {
            light: sel(),
            op: LightOp::Scale(0.5)
        }
    );
    assert_eq!(
        at(10.0)[0],
        Edit::Light {
            light: sel(),
            op: LightOp::Scale(0.0)
        },
        "held after the last key"
    );
    assert_eq!(at(0.5)[1], Edit::ShScale(1.25));
    assert_eq!(at(-1.0)[1], Edit::ShScale(1.0));
    assert_eq!(at(1.0)[2], light(0, LightOp::Tint([1.0, 0.875, 0.75])));
    match at(1.0)[3] {
        Edit::Light {
            op: LightOp::Exponent(g),
            ..
        } => assert!((g - 2.0).abs() < 1e-12, "exponent in log space: {g}"),
        ref e => panic!("{e:?}"),
    }
    assert_eq!(at(1.0).len(), 4);
    // A track sample is an ordinary edit set.
    let lights = default_lights(3, 12.0);
    let (mut x, mut e) = (vec![1.0; 4], vec![[1.0; 3]; 3]);
    track
        .at(2.0)
        .apply_to_fit(&lights, &mut x, &mut e, true)
        .unwrap();
    assert_eq!(x[0], 2.0);
    assert_eq!(e[1], [0.5; 3]);
}
