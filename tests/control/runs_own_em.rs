//! The control server once showed the built-in EM's thumbnail when the run's EM failed to
//! load. Now the run's own EM is shown, or the server does not start and the error names the file.

use crate::control_util::*;
use relume::control::state_for_run;
use relume::process::{LiveControls, Overrides, RunFile};
use std::sync::Arc;

fn run_with_env(dir: &std::path::Path, env_file: &std::path::Path) -> RunFile {
    let rec = dir.join("rec-not-read");
    let p = run_file(dir, &rec, &dir.join("out"));
    let text = std::fs::read_to_string(&p)
        .unwrap()
        .replace("[env]\n", &format!("[env]\nfile = {:?}\n", env_file));
    std::fs::write(&p, text).unwrap();
    RunFile::load(&p).unwrap()
}

#[test]
fn control_state_for_a_run_whose_em_fails_to_load_is_an_error_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("broken.exr");
    std::fs::write(&bad, b"not an exr at all").unwrap();
    let run = run_with_env(dir.path(), &bad);
    let e = match state_for_run(
        &run,
        &Overrides::default(),
        Arc::new(LiveControls::default()),
    ) {
        Ok(_) => panic!("a broken EM must not fall back to the built-in map"),
        Err(e) => e.to_string(),
    };
    assert!(e.contains("broken.exr"), "{e}");
}

#[test]
fn control_state_shows_the_runs_own_em() {
    let dir = tempfile::tempdir().unwrap();
    // A uniform orange map: its thumbnail is uniform orange, unlike the built-in sky.
    let em = relume::envmap::EnvMap::from_pixels(64, 32, vec![[1.0, 0.5, 0.0]; 64 * 32]);
    let p = dir.path().join("orange.exr");
    relume::envmap::io::write_exr(&p, &em, false).unwrap();
    let run = run_with_env(dir.path(), &p);
    let st = state_for_run(
        &run,
        &Overrides::default(),
        Arc::new(LiveControls::default()),
    )
    .unwrap();
    let mut builtin = relume::control::state::ControlState::new(
        Arc::new(LiveControls::default()),
        &[],
        true,
        Vec::new(),
    );
    builtin.set_em(&relume::method::procedural_em(256));
    assert!(st.em_png.is_some());
    assert_ne!(st.em_png, builtin.em_png);
    let mut own = relume::control::state::ControlState::new(
        Arc::new(LiveControls::default()),
        &[],
        true,
        Vec::new(),
    );
    own.set_em(&em);
    assert_eq!(st.em_png, own.em_png);
}
