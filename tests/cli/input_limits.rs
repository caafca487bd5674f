//! Inputs that crashed the binary now end with a message naming the input and what is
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
fn fit_with_a_hundred_thousand_local_lights_is_refused_not_an_allocation_abort() {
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
fn a_uniform_only_condition_set_in_a_run_file_is_refused_not_an_assertion() {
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
fn replay_test_on_a_fresh_clone_says_to_record_the_capture_first() {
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
        err.contains("manifest.json")
            && err.contains("record it first")
            && err.contains("relume capture"),
        "{err}"
    );
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn simulate_capture_and_demo_flags_out_of_range_exit_2_naming_the_flag() {
    let dir = tempfile::tempdir().unwrap();
    let out = |k: &str| dir.path().join(k).to_str().unwrap().to_owned();
    let cases: [(Vec<String>, &str); 5] = [
        // NaN scene time: rendered a NaN pose (exit 0) before
        (
            vec![
                "simulate".into(),
                "--scene".into(),
                "sphere".into(),
                "--out".into(),
                out("a"),
                "--time".into(),
                "nan".into(),
            ],
            "invalid value 'nan' for '--time <TIME>': \"nan\": must be a finite number",
        ),
        // a demo with no cycle to relight: exit 0 with nothing relit before
        (
            vec![
                "demo".into(),
                "--frames".into(),
                "0".into(),
                "--out".into(),
                out("b"),
            ],
            "--frames 0: allowed range is 20..=14400",
        ),
        // 1e-300 fps: timestamps of 1e300 s (exit 0) before
        (
            vec![
                "capture".into(),
                "--scene".into(),
                "sphere".into(),
                "--out".into(),
                out("c"),
                "--frames".into(),
                "5".into(),
                "--fps".into(),
                "1e-300".into(),
            ],
            "--fps 1e-300: allowed range is 0.001..=100000",
        ),
        // named the manifest the user never wrote, before
        (
            vec![
                "capture".into(),
                "--scene".into(),
                "sphere".into(),
                "--out".into(),
                out("d"),
                "--frames".into(),
                "5".into(),
                "--tracking-period".into(),
                "0".into(),
            ],
            "--tracking-period 0: T − 1 must be a positive multiple of the 20 conditions",
        ),
        (
            vec![
                "capture".into(),
                "--scene".into(),
                "sphere".into(),
                "--out".into(),
                out("e"),
                "--frames".into(),
                "5".into(),
                "--drop".into(),
                "7".into(),
            ],
            "--drop 7: allowed range is 0..5",
        ),
    ];
    for (args, want) in cases {
        let a: Vec<&str> = args.iter().map(String::as_str).collect();
        let (code, err) = relume(&a);
        assert_eq!(code, Some(2), "{a:?}: {err}");
        assert!(err.contains(want), "{a:?}: {err}");
    }
}

/// Every float flag of every subcommand (found from the CLI's own definition, so a new flag is
/// covered) refuses NaN and the infinities with a usage error naming the flag, before any job
/// runs (`relume relight --w-max nan` once panicked in `f64::clamp`).
#[test]
fn every_float_flag_refuses_nan_and_infinity_naming_the_flag() {
    use clap::{CommandFactory, Parser};
    let float_ids = [
        clap::builder::ValueParser::new(relume::cli::finite_f64).type_id(),
        clap::builder::ValueParser::new(relume::cli::finite_f32).type_id(),
        clap::builder::ValueParser::from(clap::value_parser!(f64)).type_id(),
        clap::builder::ValueParser::from(clap::value_parser!(f32)).type_id(),
    ];
    let cli = relume::cli::Cli::command();
    let mut checked = Vec::new();
    for sub in cli.get_subcommands() {
        for arg in sub.get_arguments() {
            let Some(long) = arg.get_long() else { continue };
            if !float_ids.contains(&arg.get_value_parser().type_id()) {
                continue;
            }
            for bad in ["nan", "NaN", "inf", "-inf", "infinity", "1e999"] {
                let flag = format!("--{long}");
                // `--flag=VALUE`, so that `-inf` is a value and not a flag.
                let given = format!("{flag}={bad}");
                let argv = ["relume", sub.get_name(), given.as_str()];
                let err = match relume::cli::Cli::try_parse_from(argv) {
                    Ok(_) => panic!("`relume {} {flag} {bad}` was accepted", sub.get_name()),
                    Err(e) => e,
                };
                assert_eq!(
                    err.kind(),
                    clap::error::ErrorKind::ValueValidation,
                    "relume {} {flag} {bad}: {err}",
                    sub.get_name()
                );
                let text = err.to_string();
                assert!(text.contains(&flag) && text.contains("finite"), "{text}");
            }
            checked.push(format!("{} --{long}", sub.get_name()));
        }
    }
    // The float flags the CLI has today (fit and demo share theirs); a parser that found none
    // would check nothing and pass.
    for want in [
        "fit --w-max",
        "relight --w-max",
        "relight --exposure",
        "process --lambda",
        "simulate --time",
        "capture --fps",
        "capture --truth-at",
        "eval --width-deg",
        "demo --width-deg",
    ] {
        assert!(
            checked.iter().any(|c| c == want),
            "{want} not found among {checked:?}"
        );
    }
}
