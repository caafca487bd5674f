//! A photograph directory's `index.json` and `relume relight`'s flags are checked before
//! they reach the basis code: a huge SH `order` or `index` (which sized a pattern table), a basis of
//! uniform photographs only (an assertion in `factor.rs`) and `--work-width 0`/`1` (an assertion on
//! the working resolution) are errors naming the file, the photograph and the allowed values.

use crate::photos_util::relume;
use relume::photos::{load_dir, PhotosError};
use std::path::{Path, PathBuf};

/// A small simulated photograph directory (4 SH + 6 local lights at 16×16 px) in `d`.
fn simulated_photos(d: &Path) -> PathBuf {
    crate::photos_util::simulated_photos(d, 16)
}

/// Rewrites `index.json` of `photos` with `edit` applied to its JSON.
fn edit_index(photos: &Path, edit: impl FnOnce(&mut serde_json::Value)) {
    let ipath = photos.join("index.json");
    let mut v: serde_json::Value = serde_json::from_slice(&std::fs::read(&ipath).unwrap()).unwrap();
    edit(&mut v);
    std::fs::write(&ipath, serde_json::to_vec_pretty(&v).unwrap()).unwrap();
}

/// The last SH photograph entry (not sh_00, which the basis needs).
fn last_sh(v: &mut serde_json::Value) -> &mut serde_json::Value {
    v["photos"]
        .as_array_mut()
        .unwrap()
        .iter_mut()
        .rev()
        .find(|p| p["kind"] == "sh")
        .expect("an SH photograph")
}

fn load_err(photos: &Path) -> PhotosError {
    match load_dir(photos) {
        Ok(_) => panic!("{} loaded", photos.display()),
        Err(e) => e,
    }
}

#[test]
fn huge_sh_index_or_order_is_a_range_error_naming_file_and_photo() {
    let d = tempfile::tempdir().unwrap();
    let photos = simulated_photos(d.path());
    let ipath = photos.join("index.json");
    let original = std::fs::read(&ipath).unwrap();
    let cases: [(&str, u64, &str); 4] = [
        ("index", u64::MAX, "0..=3"),
        ("index", 4, "0..=3"),
        ("order", 1 << 40, "0..=8"),
        ("order", 9, "0..=8"),
    ];
    for (field, value, allowed) in cases {
        std::fs::write(&ipath, &original).unwrap();
        let mut name = String::new();
        edit_index(&photos, |v| {
            let p = last_sh(v);
            name = p["name"].as_str().unwrap().to_string();
            p[field] = value.into();
        });
        let e = load_err(&photos);
        let msg = e.to_string();
        match &e {
            PhotosError::ShOutOfRange {
                path,
                name: n,
                field: f,
                value: got,
                ..
            } => {
                assert_eq!(path, &ipath);
                assert_eq!(n, &name);
                assert_eq!(*f, field);
                assert_eq!(*got as u64, value);
            }
            other => panic!("{field} = {value}: not a range error: {other}"),
        }
        for part in [
            ipath.display().to_string(),
            format!("photo {name}"),
            format!("SH {field} {value}"),
            format!("allowed: {allowed}"),
        ] {
            assert!(msg.contains(&part), "{msg:?} lacks {part:?}");
        }
    }
    // The largest order `relume fit --sh-order` takes, and its last index, still load.
    std::fs::write(&ipath, &original).unwrap();
    edit_index(&photos, |v| {
        let p = last_sh(v);
        p["order"] = 8.into();
        p["index"] = 80.into();
    });
    assert!(load_dir(&photos).is_ok());
}

#[test]
fn uniform_only_index_names_the_file_and_what_a_basis_needs() {
    let d = tempfile::tempdir().unwrap();
    let photos = simulated_photos(d.path());
    edit_index(&photos, |v| {
        let list = v["photos"].as_array_mut().unwrap();
        list.truncate(2);
        for p in list {
            p["kind"] = "uniform".into();
        }
    });
    let e = load_err(&photos);
    assert!(matches!(e, PhotosError::NoShOrLights { .. }), "{e}");
    let msg = e.to_string();
    let ipath = photos.join("index.json").display().to_string();
    for part in [
        ipath.as_str(),
        "a basis needs SH photographs",
        "local-light",
    ] {
        assert!(msg.contains(part), "{msg:?} lacks {part:?}");
    }
    // `relume relight` exits with that message, not the assertion in factor.rs.
    let env = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/envmaps/valid/forest.exr");
    let out = d.path().join("out.exr");
    let o = relume(&[
        "relight",
        "--photos",
        photos.to_str().unwrap(),
        "--env",
        env.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "an input error exits 2: {stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(stderr.contains("a basis needs SH photographs"), "{stderr}");
}

#[test]
fn relight_work_width_is_checked_as_fit_checks_it() {
    let d = tempfile::tempdir().unwrap();
    let photos = simulated_photos(d.path());
    let env = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/envmaps/valid/forest.exr");
    let run = |w: &str| {
        let out = d.path().join(format!("out_{w}.exr"));
        let o = relume(&[
            "relight",
            "--photos",
            photos.to_str().unwrap(),
            "--env",
            env.to_str().unwrap(),
            "--work-width",
            w,
            "--out",
            out.to_str().unwrap(),
        ]);
        (o, out)
    };
    for w in ["0", "1", "3", "2048", "4098"] {
        let (o, out) = run(w);
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "--work-width {w}: an input error");
        assert!(!stderr.contains("panicked"), "{stderr}");
        let want = format!("--work-width {w}: allowed: even numbers in 2..=1024");
        assert!(stderr.contains(&want), "{stderr}");
        assert!(!out.exists());
        // `relume fit` says the same of the same flag.
        let f = relume(&["fit", "--env", env.to_str().unwrap(), "--work-width", w]);
        assert_eq!(f.status.code(), Some(2));
        assert!(String::from_utf8_lossy(&f.stderr).contains(&want));
    }
    let (o, out) = run("8");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(out.exists());
}
