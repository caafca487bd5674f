//! The long offline commands show a progress bar with an ETA on a terminal and
//! nothing when stderr is not one. `relume capture` and `relume simulate --olat` run twice: under
//! a pseudo-terminal (util-linux `script`, part of every Debian install; a missing `script` fails
//! the test rather than skipping it), where the bar's count, phase and ETA must appear, and with
//! stderr piped, where none of it may.

use std::process::Command;

fn relume() -> &'static str {
    env!("CARGO_BIN_EXE_relume")
}

/// Runs `args` under a pseudo-terminal; the terminal's transcript.
fn on_terminal(args: &[&str]) -> String {
    let cmd = std::iter::once(relume())
        .chain(args.iter().copied())
        .collect::<Vec<_>>()
        .join(" ");
    let out = Command::new("script")
        .args(["-qec", &cmd, "/dev/null"])
        .output()
        .expect("util-linux `script` (Debian bsdutils) runs the command under a pseudo-terminal");
    assert!(out.status.success(), "{cmd}: {out:?}");
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Runs `args` with stdout and stderr piped; stderr.
fn piped(args: &[&str]) -> String {
    let out = Command::new(relume()).args(args).output().unwrap();
    assert!(out.status.success(), "{args:?}: {out:?}");
    String::from_utf8_lossy(&out.stderr).into_owned()
}

#[test]
fn capture_draws_a_bar_on_a_terminal_only() {
    let dir = tempfile::tempdir().unwrap();
    let a = dir.path().join("a");
    let b = dir.path().join("b");
    let args = |out: &std::path::Path| {
        vec![
            "capture".to_string(),
            "--out".into(),
            out.display().to_string(),
            "--size".into(),
            "24x24".into(),
            "--frames".into(),
            "42".into(),
        ]
    };
    let tty = on_terminal(&args(&a).iter().map(String::as_str).collect::<Vec<_>>());
    // indicatif rate-limits its redraws, so the last count may not be drawn before the bar is
    // cleared; the total and the phase are on every line.
    for want in ["capture", "/42 frames written", "ETA"] {
        assert!(tty.contains(want), "no `{want}` on the terminal: {tty:?}");
    }
    let err = piped(&args(&b).iter().map(String::as_str).collect::<Vec<_>>());
    assert!(
        !err.contains("ETA") && !err.contains('\r'),
        "a bar on a pipe: {err:?}"
    );
    // The same recording either way.
    let manifest = |d: &std::path::Path| std::fs::read(d.join("manifest.json")).unwrap();
    assert_eq!(manifest(&a), manifest(&b));
}

#[test]
fn simulate_olat_draws_its_phases_on_a_terminal_only() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("sim");
    let o = out.display().to_string();
    let tty = on_terminal(&["simulate", "--out", &o, "--olat", "--stage", "ls156"]);
    // Rows of the 256² default camera, then the 156 LEDs' files.
    for want in [
        "simulate",
        "/256 OLAT rows",
        "/156 OLAT files written",
        "ETA",
    ] {
        assert!(tty.contains(want), "no `{want}` on the terminal: {tty:?}");
    }
    let out2 = dir.path().join("sim2");
    let err = piped(&[
        "simulate",
        "--out",
        &out2.display().to_string(),
        "--stage",
        "ls156",
    ]);
    assert!(!err.contains("ETA"), "a bar on a pipe: {err:?}");
}
