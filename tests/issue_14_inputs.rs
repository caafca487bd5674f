//! Issue 14: inputs that crashed the binary now end with a message naming the input and what is
//! allowed.

use std::process::Command;

fn relume(args: &[&str]) -> (bool, String) {
    let o = Command::new(env!("CARGO_BIN_EXE_relume"))
        .args(args)
        .output()
        .unwrap();
    (
        o.status.success(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

#[test]
fn issue_14_fit_with_a_hundred_thousand_local_lights_is_refused_not_an_allocation_abort() {
    let env = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/envmaps/valid/city.exr"
    );
    let (ok, err) = relume(&["fit", "--env", env, "--local-lights", "100000"]);
    assert!(!ok);
    assert!(
        err.contains("--local-lights 100000") && err.contains("0..=512"),
        "{err}"
    );
    assert!(!err.contains("memory allocation"), "{err}");
}

#[test]
fn issue_14_a_uniform_only_condition_set_in_a_run_file_is_refused_not_an_assertion() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("u.toml");
    // The recording does not exist: the condition set must be refused first, before any frame.
    std::fs::write(
        &run,
        "[source]\nrecording = \"none\"\n[basis]\nstage = \"ls253\"\nconditions = \"uniform\"\n",
    )
    .unwrap();
    let (ok, err) = relume(&["process", run.to_str().unwrap()]);
    assert!(!ok);
    assert!(
        err.contains("uniform") && err.contains("needs SH patterns or at least one local light"),
        "{err}"
    );
    assert!(!err.contains("panicked"), "{err}");
}
