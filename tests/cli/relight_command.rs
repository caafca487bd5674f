//! `relume relight`: basis photographs written by `relume simulate` relit against an EM, with edits
//! from the command line and from an edit file.

use crate::photos_util::relume;
use std::path::Path;

#[test]
fn relight_from_a_simulated_photo_directory_with_edits() {
    let d = tempfile::tempdir().unwrap();
    let photos = crate::photos_util::simulated_photos(d.path(), 24);
    let env = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/envmaps/valid/forest.exr");
    let run = |name: &str, extra: &[&str]| -> Vec<u8> {
        let out = d.path().join(name);
        let mut a = vec![
            "relight",
            "--photos",
            photos.to_str().unwrap(),
            "--env",
            env.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ];
        a.extend_from_slice(extra);
        let o = relume(&a);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        std::fs::read(&out).unwrap()
    };
    let base = run("base.exr", &[]);
    let ident = run(
        "ident.exr",
        &[
            "--edit",
            "light=L0:scale=1",
            "--edit",
            "light=L1:exponent=1",
        ],
    );
    assert_eq!(base, ident, "identity edits change nothing");
    let ef = d.path().join("edits.toml");
    std::fs::write(
        &ef,
        "[[edits]]\nlight = \"L0\"\nremove = true\n[[edits]]\nlight = \"L1\"\nwiden = 0.5\n",
    )
    .unwrap();
    let edited = run("edited.exr", &["--edit-file", ef.to_str().unwrap()]);
    assert_ne!(base, edited);
    // A bad edit names the token.
    let o = relume(&[
        "relight",
        "--photos",
        photos.to_str().unwrap(),
        "--env",
        env.to_str().unwrap(),
        "--out",
        "x.exr",
        "--edit",
        "light=L0:scael=2",
    ]);
    assert!(!o.status.success());
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("scael"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
}
