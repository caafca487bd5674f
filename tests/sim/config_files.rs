//! Configuration files of the simulator: stage layouts and their cells, the paper's condition
//! budgets and SH scale/offset, scene parsing with errors that name the file and key, the OBJ reader.

use glam::DVec3;
use relume::sh::eval_basis;
use relume::sim::conditions::{ConditionKind, SetSpec};
use relume::sim::obj::parse_obj;
use relume::sim::scene::{Scene, BUILTIN_SCENES};
use relume::sim::stage::{parse_light_directions, Stage};
use relume::stage::load_stage;
use std::f64::consts::PI;
use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

#[test]
fn paper_stages_cells_sum_to_4pi_and_are_near_equal() {
    for (name, n) in [("ls156", 156), ("ls253", 253)] {
        let s = load_stage(name).unwrap();
        assert_eq!(s.len(), n);
        let total = s.covered_solid_angle();
        assert!((total - 4.0 * PI).abs() < 1e-3, "{name}: {total}");
        let mean = 4.0 * PI / n as f64;
        for (j, a) in s.solid_angles.iter().enumerate() {
            assert!(
                (a / mean - 1.0).abs() < 0.15,
                "{name} LED {j}: {a} vs {mean}"
            );
        }
        for d in &s.dirs {
            assert!((d.length() - 1.0).abs() < 1e-12);
        }
    }
}

#[test]
fn light_directions_file_stage_equals_the_rule_stage() {
    let a = Stage::load(&root().join("configs/stages/ls156.toml")).unwrap();
    let b = Stage::load(&root().join("configs/stages/ls156_file.toml")).unwrap();
    assert_eq!(a.len(), b.len());
    for (x, y) in a.dirs.iter().zip(&b.dirs) {
        assert!((*x - *y).length() < 1e-8);
    }
    // Round trip through the written form.
    let text = a.to_light_directions();
    let back = parse_light_directions(&text, Path::new("x.txt"), false).unwrap();
    assert!(back
        .iter()
        .zip(&a.dirs)
        .all(|(p, q)| (*p - *q).length() < 1e-8));
    // Z-up files are turned to Y-up: (x, y, z) -> (x, z, -y).
    let z = parse_light_directions("0 0 1\n", Path::new("z.txt"), true).unwrap();
    assert!((z[0] - DVec3::Y).length() < 1e-12);
}

#[test]
fn partial_dome_cells_cover_only_the_lit_region() {
    let s = Stage::load(&root().join("configs/stages/dome_upper.toml")).unwrap();
    let want = 2.0 * PI * (1.0 - (-30f64).to_radians().sin());
    assert!(
        (s.covered_solid_angle() / want - 1.0).abs() < 2e-3,
        "{} vs {want}",
        s.covered_solid_angle()
    );
    assert!(s.dirs.iter().all(|d| d.y >= (-30f64).to_radians().sin()));
}

#[test]
fn bad_direction_files_name_the_line() {
    let e = parse_light_directions("0 1 0\n1 2\n", Path::new("dirs.txt"), false)
        .unwrap_err()
        .to_string();
    assert!(e.contains("dirs.txt:2"), "{e}");
    let e = parse_light_directions("0 0 0\n", Path::new("dirs.txt"), false)
        .unwrap_err()
        .to_string();
    assert!(e.contains("dirs.txt:1") && e.contains("zero"), "{e}");
}

#[test]
fn paper_budgets_have_the_stated_conditions_and_sh_scale_offset_undo_the_patterns() {
    let stage = load_stage("ls253").unwrap();
    for (name, sh, local) in [
        ("9+11", 9, 11),
        ("4+6", 4, 6),
        ("4+16", 4, 16),
        ("16+4", 16, 4),
    ] {
        let spec = SetSpec::load(name).unwrap();
        assert_eq!(spec.budget(), sh + local, "{name}");
        let set = spec.build(&stage);
        // N photographs: the Y_00 pattern is the uniform light, no separate all-on frame.
        assert_eq!(set.conditions.len(), sh + local, "{name}: SH + local");
        let n_sh = set
            .conditions
            .iter()
            .filter(|c| matches!(c.kind, ConditionKind::Sh { .. }))
            .count();
        let n_local = set
            .conditions
            .iter()
            .filter(|c| matches!(c.kind, ConditionKind::Local { .. }))
            .count();
        assert_eq!((n_sh, n_local), (sh, local));
        assert!(set.uniform_index().is_none());
        assert!(
            set.conditions[0].pattern.iter().all(|&p| p == 1.0),
            "{name}: Y_00 is all-on"
        );
        let order = spec.sh_order.unwrap();
        for c in &set.conditions {
            assert!(
                c.pattern.iter().all(|p| (0.0..=1.0).contains(p)),
                "{name} {}",
                c.name
            );
            if let ConditionKind::Sh { index, .. } = c.kind {
                let sp = c.stage_pattern().unwrap();
                let mut y = vec![0.0; (order + 1) * (order + 1)];
                for (d, p) in stage.dirs.iter().zip(&c.pattern) {
                    eval_basis(order, *d, &mut y);
                    assert!(
                        (sp.unscale(*p) - y[index]).abs() < 1e-9,
                        "{name} {}",
                        c.name
                    );
                }
            }
            if let ConditionKind::Local { dir, .. } = c.kind {
                // Peak near the LED closest to the lobe.
                let dir = DVec3::from_array(dir);
                let j = relume::sim::stage::nearest(&stage.dirs, dir);
                let max = c.pattern.iter().copied().fold(0.0, f64::max);
                assert_eq!(c.pattern[j], max);
                assert!(dir.y > 0.0, "local lights on the upper hemisphere");
            }
        }
    }
    let olat = SetSpec::load("olat").unwrap().build(&stage);
    assert_eq!(olat.conditions.len(), 253);
    assert_eq!(
        SetSpec::load("sh4").unwrap().build(&stage).conditions.len(),
        25,
        "order 4: 25 patterns, Y_00 among them"
    );
}

#[test]
fn every_scene_file_parses_and_the_built_ins_match_their_files() {
    for (name, text) in BUILTIN_SCENES {
        let file = root().join(format!("configs/scenes/{name}.toml"));
        assert_eq!(
            std::fs::read_to_string(&file).unwrap(),
            text,
            "{name} embedded == file"
        );
        let s = Scene::load(name).unwrap();
        assert_eq!(s.name, name);
    }
    assert_eq!(Scene::default_scene().name, "head");
    let plant = Scene::load("plant").unwrap();
    assert!(plant.objects.len() > 50, "many leaves");
    let rock = Scene::load(
        root()
            .join("configs/scenes/rock_on_floor.toml")
            .to_str()
            .unwrap(),
    )
    .unwrap();
    assert!(
        rock.objects.iter().any(|o| !o.shape.is_convex()),
        "the OBJ mesh loaded"
    );
}

#[test]
fn scene_errors_name_the_file_line_and_key() {
    let good = std::fs::read_to_string(root().join("configs/scenes/sphere.toml")).unwrap();
    let p = Path::new("scenes/bad.toml");
    let bad = good.replace(
        "albedo = [0.8, 0.8, 0.8]",
        "albedo = [0.8, 0.8, 0.8]\ncolour = 1",
    );
    let e = Scene::from_toml(&bad, p, None).unwrap_err().to_string();
    assert!(
        e.contains("scenes/bad.toml") && e.contains("colour") && e.contains("line"),
        "{e}"
    );
    let bad = good.replace(
        "effects = [\"shadows\"]",
        "effects = [\"shadows\", \"bloom\"]",
    );
    let e = Scene::from_toml(&bad, p, None).unwrap_err().to_string();
    assert!(
        e.contains("effects[1]") && e.contains("bloom") && e.contains("interreflection"),
        "{e}"
    );
    let bad = good.replace("material = \"grey\"", "material = \"gray\"");
    let e = Scene::from_toml(&bad, p, None).unwrap_err().to_string();
    assert!(
        e.contains("objects[0].material") && e.contains("grey"),
        "{e}"
    );
    let bad = good.replace("fov_deg = 30.0", "fov_deg = 30.0\nfocal = 2");
    let e = Scene::from_toml(&bad, p, None).unwrap_err().to_string();
    assert!(e.contains("focal") && e.contains("camera"), "{e}");
}

#[test]
fn obj_reader_triangulates_polygons_and_reports_bad_lines() {
    let text = "# quad + triangle\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvn 0 0 1\nf 1//1 2//1 3//1 4//1\nf -4 -3 -1\n";
    let m = parse_obj(text, Path::new("q.obj")).unwrap();
    assert_eq!(m.tris.len(), 3);
    assert_eq!(m.tris[2].0, [0, 1, 3]);
    assert_eq!(m.tris[0].1, [0, 0, 0]);
    assert_eq!(m.tris[2].1, [u32::MAX; 3]);
    let e = parse_obj("v 0 0 0\nf 1 2 3\n", Path::new("q.obj"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("q.obj:2") && e.contains("out of range"), "{e}");
    let e = parse_obj("v 0 zero 0\n", Path::new("q.obj"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("q.obj:1"), "{e}");
}
