//! The phase lock works on every condition set relume ships, through the binary.
//!
//! A camera delivers no labels, so `phase = "tracking"` and `phase = "signature"` must find the
//! schedule's phase from the frames alone. For every relightable set in `configs/conditions/`, a
//! small capture (32×32, the head scene) is recorded with and without tracking frames, replayed
//! unlabelled with a drop, a hidden drop, a duplicate, a reorder and a stall injected
//! (`[source.faults]`), and relit. Each run must lock, re-lock after the visible gap, write frames,
//! and keep its accounting (`relume process` exits non-zero when it does not).
//!
//! `olat.toml` (253 conditions) and `uniform.toml` (one all-on condition) are not relighting bases;
//! their lock is covered at the demuxer level (`pipeline/tests/demux.rs`), and `uniform` is refused
//! up front (every slot all-on: the phase is ambiguous).

use std::path::{Path, PathBuf};
use std::process::Command;

fn relume() -> Command {
    Command::new(env!("CARGO_BIN_EXE_relume"))
}

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The head scene at 32×32 (the lock needs brightness, not detail).
fn small_scene(dir: &Path) -> PathBuf {
    let text = std::fs::read_to_string(repo().join("configs/scenes/head.toml")).unwrap();
    let text = text
        .replace("width = 256", "width = 32")
        .replace("height = 256", "height = 32");
    let p = dir.join("head32.toml");
    std::fs::write(&p, text).unwrap();
    p
}

fn capture(dir: &Path, scene: &Path, set: &str, frames: u64, tracking: Option<u32>) -> PathBuf {
    let out = dir.join(format!("cap-{}-{}", set, tracking.unwrap_or(0)));
    let mut c = relume();
    c.args(["capture", "--stage", "ls253", "--no-exr", "--frames"])
        .arg(frames.to_string())
        .arg("--scene")
        .arg(scene)
        .arg("--conditions")
        .arg(
            repo()
                .join("configs/conditions")
                .join(format!("{set}.toml")),
        )
        .arg("--out")
        .arg(&out);
    if let Some(t) = tracking {
        c.args(["--tracking-period", &t.to_string()]);
    }
    let o = c.output().unwrap();
    assert!(
        o.status.success(),
        "capture {set}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    out
}

fn conditions(set: &str) -> usize {
    let text = std::fs::read_to_string(
        repo()
            .join("configs/conditions")
            .join(format!("{set}.toml")),
    )
    .unwrap();
    let v: toml::Value = toml::from_str(&text).unwrap();
    let sh = v
        .get("sh_order")
        .and_then(|x| x.as_integer())
        .map_or(0, |l| (l + 1) * (l + 1));
    let local = v
        .get("local_lights")
        .and_then(|x| x.as_integer())
        .unwrap_or(0);
    (sh + local) as usize
}

/// Runs `relume process` on `rec`, unlabelled, with faults; returns the JSON summary.
fn process(
    dir: &Path,
    rec: &Path,
    set: &str,
    phase: &str,
    mode: &str,
    period: u64,
) -> serde_json::Value {
    // Faults placed after the first lock (two periods), each a period apart.
    let f = |k: u64| 3 * period + k * period + 2;
    let run = format!(
        r#"[source]
recording = "{rec}"
strip_labels = true
[source.faults]
drop = [{d}]
drop_hidden = [{dh}]
duplicate = [{du}]
swap = [{sw}]
stall = [[{st}, 30]]
[basis]
stage = "ls253"
conditions = "{cond}"
[demux]
mode = "{mode}"
phase = "{phase}"
[fit]
work_width = 16
[output]
sink = "exr:{out}"
"#,
        rec = rec.display(),
        d = f(0),
        dh = f(2),
        du = f(3),
        sw = f(4),
        st = f(5),
        cond = repo()
            .join("configs/conditions")
            .join(format!("{set}.toml"))
            .display(),
        out = dir.join(format!("out-{set}-{phase}-{mode}")).display(),
    );
    let p = dir.join(format!("run-{set}-{phase}-{mode}.toml"));
    std::fs::write(&p, run).unwrap();
    let o = relume()
        .arg("process")
        .arg(&p)
        .arg("--json")
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "{set} {phase} {mode}: relume process failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_slice(&o.stdout).expect("a JSON summary")
}

fn check(s: &serde_json::Value, what: &str) {
    let u = |k: &str| {
        s[k].as_u64()
            .unwrap_or_else(|| panic!("{what}: no {k} in {s}"))
    };
    assert!(u("output_frames") > 0, "{what}: no frame written: {s}");
    assert_eq!(
        u("input_frames"),
        u("used_frames") + u("dropped_frames") + u("rejected_frames"),
        "{what}: frame accounting"
    );
    assert_eq!(
        u("output_frames") + u("skipped_steps"),
        u("time_steps"),
        "{what}: step accounting"
    );
    let locks = s["demux"]["locks"].as_u64().unwrap();
    // The visible drop is a gap: the lock is dropped there and must be found again.
    assert!(
        locks >= 2,
        "{what}: {locks} locks; the lock must re-acquire after the gap: {s}"
    );
    assert!(
        s["demux"]["duplicates"].as_u64().unwrap() >= 1,
        "{what}: the injected duplicate was not rejected as one"
    );
}

#[test]
fn phase_lock_on_every_condition_set_through_the_binary() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = small_scene(tmp.path());
    for set in [
        "budget_9_11",
        "budget_4_6",
        "budget_4_16",
        "budget_16_4",
        "sh2",
        "sh4",
    ] {
        let n = conditions(set) as u64;
        // With tracking frames (period N + 1): both locks.
        let t = n + 1;
        let rec = capture(tmp.path(), &scene, set, 12 * t, Some(t as u32));
        check(
            &process(tmp.path(), &rec, set, "tracking", "block", t),
            &format!("{set} tracking/tracking"),
        );
        check(
            &process(tmp.path(), &rec, set, "signature", "sliding", t),
            &format!("{set} tracking/signature"),
        );
        // Without tracking frames: the SH budgets' Y_00 is the all-on slot.
        let rec = capture(tmp.path(), &scene, set, 12 * n, None);
        check(
            &process(tmp.path(), &rec, set, "tracking", "sliding", n),
            &format!("{set} no-tracking/tracking"),
        );
        check(
            &process(tmp.path(), &rec, set, "signature", "block", n),
            &format!("{set} no-tracking/signature"),
        );
    }
}

#[test]
fn a_missing_recording_says_how_to_record_it() {
    let tmp = tempfile::tempdir().unwrap();
    let run = format!(
        "[source]\nrecording = \"{}\"\n[basis]\nstage = \"ls253\"\nconditions = \"{}\"\n[demux]\nphase = \"tracking\"\n",
        tmp.path().join("none").display(),
        repo().join("configs/conditions/budget_9_11.toml").display()
    );
    let p = tmp.path().join("r.toml");
    std::fs::write(&p, run).unwrap();
    let o = relume().arg("process").arg(&p).output().unwrap();
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    // A missing recording says how to make it.
    assert!(e.contains("relume capture"), "{e}");
}
