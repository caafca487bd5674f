//! Issue 14: inputs that crashed the binary now end with a message naming the input and what is
//! allowed.

use std::process::Command;

fn relume(args: &[&str]) -> (Option<i32>, String) {
    let o = Command::new(env!("CARGO_BIN_EXE_relume"))
        .args(args)
        .output()
        .unwrap();
    (
        o.status.code(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

#[test]
fn issue_14_fit_with_a_hundred_thousand_local_lights_is_refused_not_an_allocation_abort() {
    let env = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/envmaps/valid/city.exr"
    );
    let (code, err) = relume(&["fit", "--env", env, "--local-lights", "100000"]);
    assert_eq!(code, Some(2), "an input error exits 2: {err}");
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
    let (code, err) = relume(&["process", run.to_str().unwrap()]);
    assert_eq!(code, Some(2), "an input error exits 2: {err}");
    assert!(
        err.contains("uniform") && err.contains("needs SH patterns or at least one local light"),
        "{err}"
    );
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn issue_14_replay_test_on_a_fresh_clone_says_to_record_the_capture_first() {
    // configs/runs/replay-test.toml names a recording under target/ that a fresh clone has not
    // made: the error must say so and how to record it. A copy of the run file in a temporary
    // folder stands for the fresh clone (its relative paths resolve from there).
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/configs/runs/replay-test.toml"
    ))
    .unwrap();
    let run = dir.path().join("runs/replay-test.toml");
    std::fs::create_dir_all(run.parent().unwrap()).unwrap();
    std::fs::write(&run, text).unwrap();
    let (code, err) = relume(&["process", run.to_str().unwrap()]);
    assert_eq!(code, Some(2), "an input error exits 2: {err}");
    assert!(
        err.contains("manifest.json") && err.contains("record it first") && err.contains("relume capture"),
        "{err}"
    );
    assert!(!err.contains("panicked"), "{err}");
}
