//! Shared by the `relume relight` tests: run the binary, and make a small simulated photograph
//! directory (the sphere scene, 4 SH + 6 local lights on ls156) with `relume simulate`.

use std::path::{Path, PathBuf};
use std::process::Command;

pub fn relume(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_relume"))
        .args(args)
        .output()
        .unwrap()
}

/// `relume simulate` of the sphere at `size`×`size` px into `d/photos`.
pub fn simulated_photos(d: &Path, size: usize) -> PathBuf {
    let scene = d.join("small.toml");
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/scenes/sphere.toml"),
    )
    .unwrap()
    .replace("width = 256", &format!("width = {size}"))
    .replace("height = 256", &format!("height = {size}"));
    std::fs::write(&scene, text).unwrap();
    let photos = d.join("photos");
    let o = relume(&[
        "simulate",
        "--scene",
        scene.to_str().unwrap(),
        "--stage",
        "ls156",
        "--conditions",
        "4+6",
        "--out",
        photos.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    photos
}
