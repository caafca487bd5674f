//! Faults during a run of the real binary, each followed by a resumed run whose output
//! must be identical to an uninterrupted run's:
//!
//! - SIGINT at seeded points of a paced run;
//! - the disk filling up mid-run (a small tmpfs in a private mount namespace, then more space);
//! - the output folder disappearing mid-run (then coming back);
//! - a recording frame file truncated while the run reads the recording (then restored).
//!
//! After each fault the books of the interrupted run must balance (the binary prints whether
//! they do, also for a failed run), and the resumed run must write every step.
//!
//! "Identical": every output EXR has the same header attributes (as a set: the `exr` crate writes
//! custom attributes in a per-process random order) and byte-identical offset table and pixel
//! data, as `tools/same_output.py` compares.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::Duration;

const FRAMES: u64 = 200;
const FPS: f64 = 100.0; // a paced run takes FRAMES / FPS = 2 s
const STEPS: u64 = 20; // 200 frames of the 10 conditions of 4+6

fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_relume")
}

fn s(p: &Path) -> String {
    p.to_str().unwrap().to_owned()
}

fn must(o: Output, what: &str) -> Output {
    assert!(
        o.status.success(),
        "{what}: {:?}\n{}",
        o.status,
        String::from_utf8_lossy(&o.stderr)
    );
    o
}

/// A 16×16 capture of the sphere (EXR frames and the fast form) and a run file for it.
struct Fixture {
    _dir: tempfile::TempDir,
    root: PathBuf,
    rec: PathBuf,
}

impl Fixture {
    fn new() -> Self {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().to_owned();
        let text = std::fs::read_to_string(
            Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/scenes/sphere.toml"),
        )
        .unwrap()
        .replace("width = 256", "width = 16")
        .replace("height = 256", "height = 16");
        let scene = root.join("scene.toml");
        std::fs::write(&scene, text).unwrap();
        let rec = root.join("rec");
        must(
            Command::new(bin())
                .args([
                    "capture",
                    "--scene",
                    &s(&scene),
                    "--stage",
                    "ls156",
                    "--conditions",
                    "4+6",
                ])
                .args([
                    "--out",
                    &s(&rec),
                    "--frames",
                    &FRAMES.to_string(),
                    "--fps",
                    &FPS.to_string(),
                ])
                .output()
                .unwrap(),
            "capture",
        );
        Self {
            _dir: dir,
            root,
            rec,
        }
    }

    /// A run file in `dir` replaying `rec` into `dir/out` (EXR), causal fit under a spinning EM.
    fn run_file(&self, dir: &Path, rec: &Path) -> PathBuf {
        std::fs::create_dir_all(dir).unwrap();
        let p = dir.join("run.toml");
        std::fs::write(
            &p,
            format!(
                "[source]\nrecording = \"{}\"\n\n[basis]\nstage = \"ls156\"\nconditions = \"4+6\"\n\n\
                 [demux]\nmode = \"block\"\npolicy = \"skip\"\nphase = \"labels\"\n\n[env]\nspin_deg_per_s = 90.0\n\n\
                 [fit]\ntemporal = \"causal\"\nlambda = 1.0\n\n[output]\nsink = \"exr:out\"\nmode = \"offline\"\nworkers = 2\nqueue = 4\n",
                s(rec)
            ),
        )
        .unwrap();
        p
    }

    /// The uninterrupted run's output.
    fn reference(&self) -> BTreeMap<String, Vec<u8>> {
        let d = self.root.join("reference");
        let run = self.run_file(&d, &self.rec);
        must(process(&run, &[]), "reference run");
        let out = outputs(&d.join("out"));
        assert_eq!(out.len() as u64, STEPS, "every step written");
        out
    }
}

fn process(run: &Path, extra: &[&str]) -> Output {
    Command::new(bin())
        .arg("process")
        .arg(run)
        .arg("--json")
        .args(extra)
        .output()
        .unwrap()
}

fn spawn_paced(run: &Path) -> std::process::Child {
    Command::new(bin())
        .arg("process")
        .arg(run)
        .args(["--json", "--realtime"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// Every file of an output folder by name; EXR files reduced to what must be identical (the
/// header attributes sorted, then the bytes after the header).
fn outputs(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut m = BTreeMap::new();
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        let name = p.file_name().unwrap().to_string_lossy().into_owned();
        let b = std::fs::read(&p).unwrap();
        m.insert(
            name,
            if b.starts_with(&[0x76, 0x2f, 0x31, 0x01]) {
                exr_canonical(&b)
            } else {
                b
            },
        );
    }
    m
}

fn exr_canonical(b: &[u8]) -> Vec<u8> {
    let mut i = 8;
    let mut attrs = BTreeMap::new();
    while b[i] != 0 {
        let n = i + b[i..].iter().position(|&x| x == 0).unwrap();
        let t = n + 1 + b[n + 1..].iter().position(|&x| x == 0).unwrap();
        let size = u32::from_le_bytes(b[t + 1..t + 5].try_into().unwrap()) as usize;
        attrs.insert(b[i..n].to_vec(), b[n + 1..t + 5 + size].to_vec());
        i = t + 5 + size;
    }
    let mut out = b[..8].to_vec();
    for (k, v) in attrs {
        out.extend(k);
        out.extend(v);
    }
    out.extend_from_slice(&b[i..]);
    out
}

fn assert_identical(got: &BTreeMap<String, Vec<u8>>, want: &BTreeMap<String, Vec<u8>>, what: &str) {
    let names = |m: &BTreeMap<String, Vec<u8>>| m.keys().cloned().collect::<Vec<_>>();
    assert_eq!(
        names(got),
        names(want),
        "{what}: the same files (no temporary file left)"
    );
    for (k, v) in want {
        assert!(
            got[k] == *v,
            "{what}: {k} differs from the uninterrupted run"
        );
    }
}

/// The resumed run: it must write (or find written) every step and balance its books.
fn resume(run: &Path, what: &str) {
    let o = must(process(run, &[]), &format!("{what}: resumed run"));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(
        v["output_frames"], STEPS,
        "{what}: resumed run writes every step: {v}"
    );
    assert_eq!(v["stopped_early"], false, "{what}");
}

/// The interrupted run failed with `code`, named what failed, and its books balanced.
fn assert_failed_cleanly(o: &Output, code: i32, names: &[&str], what: &str) {
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(code), "{what}: {err}");
    for n in names {
        assert!(err.contains(n), "{what}: the error names {n}: {err}");
    }
    assert!(!err.contains("panicked"), "{what}: {err}");
    assert!(
        err.contains("accounting of the run so far: balanced"),
        "{what}: {err}"
    );
}

#[test]
fn sigint_at_seeded_points_then_a_resumed_run_matches_the_uninterrupted_one() {
    let fx = Fixture::new();
    let want = fx.reference();
    // Fractions of the 2 s paced run (fixed seed: a spread over the run, early to late).
    for (k, frac) in [0.07, 0.31, 0.58, 0.86].into_iter().enumerate() {
        let d = fx.root.join(format!("sigint{k}"));
        let run = fx.run_file(&d, &fx.rec);
        let child = spawn_paced(&run);
        std::thread::sleep(Duration::from_secs_f64(frac * FRAMES as f64 / FPS));
        // SAFETY: kill(2) on our own child's pid.
        let rc = unsafe { libc_kill(child.id() as i32, 2) };
        assert_eq!(rc, 0);
        let o = child.wait_with_output().unwrap();
        let what = format!("SIGINT at {frac} of the run");
        // An offline run a signal stopped exits 128 + SIGINT, after writing its summary.
        assert_eq!(
            o.status.code(),
            Some(130),
            "{what}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        let u = |k: &str| v[k].as_u64().unwrap();
        assert_eq!(
            u("input_frames"),
            u("used_frames") + u("dropped_frames") + u("rejected_frames"),
            "{what}: {v}"
        );
        assert_eq!(
            u("output_frames") + u("skipped_steps"),
            u("time_steps"),
            "{what}: {v}"
        );
        assert!(
            u("output_frames") < STEPS,
            "{what}: the run was interrupted: {v}"
        );
        assert_eq!(
            outputs(&d.join("out")).len() as u64,
            u("output_frames"),
            "{what}: files = frames counted"
        );
        resume(&run, &what);
        assert_identical(&outputs(&d.join("out")), &want, &what);
    }
}

extern "C" {
    #[link_name = "kill"]
    fn libc_kill(pid: i32, sig: i32) -> i32;
    fn geteuid() -> u32;
}

#[test]
fn a_disk_that_fills_mid_run_then_a_resumed_run_with_space_matches() {
    let fx = Fixture::new();
    let want = fx.reference();
    let total: usize = want.values().map(Vec::len).sum();
    let d = fx.root.join("diskfull");
    let run = fx.run_file(&d, &fx.rec);
    let mnt = d.join("mnt");
    std::fs::create_dir_all(&mnt).unwrap();
    // In a private mount namespace: a tmpfs that holds about half the output, one run into it,
    // then the tmpfs grown to four times the output and the run resumed; the output copied out.
    let half_kib = (total / 2 / 1024).max(8);
    let script = format!(
        "set -u\n\
         mount -t tmpfs -o size={half_kib}k relume-full \"$1\" || exit 90\n\
         \"$2\" process \"$3\" --sink \"exr:$1/out\" > \"$4/first.out\" 2> \"$4/first.err\"; echo $? > \"$4/first.rc\"\n\
         mount -o remount,size={}k \"$1\" || exit 91\n\
         \"$2\" process \"$3\" --sink \"exr:$1/out\" --json > \"$4/second.out\" 2> \"$4/second.err\"; echo $? > \"$4/second.rc\"\n\
         cp -r \"$1/out\" \"$4/out\"\n",
        4 * total / 1024 + 64
    );
    // As root a private mount namespace; otherwise also a user namespace (`-r`), where an
    // unprivileged user may mount a tmpfs.
    // SAFETY: geteuid(2) has no preconditions.
    let ns: &[&str] = if unsafe { geteuid() } == 0 {
        &["-m"]
    } else {
        &["-r", "-m"]
    };
    let o = Command::new("unshare")
        .args(ns)
        .args(["sh", "-c", &script, "sh"])
        .args([s(&mnt), bin().to_owned(), s(&run), s(&d)])
        .output()
        .expect("unshare (util-linux) runs the disk-full case in a private mount namespace");
    assert!(
        o.status.success(),
        "a private tmpfs needs root or user namespaces (unshare -m / -r -m): {:?} {}",
        o.status,
        String::from_utf8_lossy(&o.stderr)
    );
    let read = |f: &str| std::fs::read_to_string(d.join(f)).unwrap();
    let first = Output {
        status: std::os::unix::process::ExitStatusExt::from_raw(
            read("first.rc").trim().parse::<i32>().unwrap() << 8,
        ),
        stdout: Vec::new(),
        stderr: read("first.err").into_bytes(),
    };
    assert_failed_cleanly(&first, 1, &["frame.0000", "space"], "disk full");
    assert_eq!(
        read("second.rc").trim(),
        "0",
        "resumed run: {}",
        read("second.err")
    );
    let v: serde_json::Value = serde_json::from_str(&read("second.out")).unwrap();
    assert_eq!(v["output_frames"], STEPS, "{v}");
    assert_identical(&outputs(&d.join("out")), &want, "disk full, then space");
}

#[test]
fn an_output_folder_that_vanishes_mid_run_then_returns_resumes_to_the_same_output() {
    let fx = Fixture::new();
    let want = fx.reference();
    let d = fx.root.join("vanish");
    let run = fx.run_file(&d, &fx.rec);
    let child = spawn_paced(&run);
    std::thread::sleep(Duration::from_secs_f64(0.5 * FRAMES as f64 / FPS));
    std::fs::rename(d.join("out"), d.join("out.away")).unwrap();
    let o = child.wait_with_output().unwrap();
    assert_failed_cleanly(&o, 1, &["frame.0000"], "output folder vanished");
    assert!(!d.join("out").exists() || outputs(&d.join("out")).is_empty());
    let _ = std::fs::remove_dir(d.join("out"));
    std::fs::rename(d.join("out.away"), d.join("out")).unwrap();
    resume(&run, "output folder back");
    assert_identical(&outputs(&d.join("out")), &want, "output folder back");
}

#[test]
fn a_frame_file_truncated_while_read_fails_naming_it_then_resumes_to_the_same_output() {
    let fx = Fixture::new();
    let want = fx.reference();
    let d = fx.root.join("truncated");
    // The recording's EXR frames (`form = "exr"`: the fast form is memory-mapped and must not
    // change while it is replayed, RECORDING.md), so the source reads each frame file when it
    // gets to it.
    let rec = d.join("rec");
    std::fs::create_dir_all(&rec).unwrap();
    for e in std::fs::read_dir(&fx.rec).unwrap() {
        let p = e.unwrap().path();
        std::fs::copy(&p, rec.join(p.file_name().unwrap())).unwrap();
    }
    let run = fx.run_file(&d, &rec);
    let text = std::fs::read_to_string(&run)
        .unwrap()
        .replace("[basis]", "form = \"exr\"\n\n[basis]");
    std::fs::write(&run, text).unwrap();
    let victim = rec.join("frame.000170.exr");
    let original = std::fs::read(&victim).unwrap();
    let child = spawn_paced(&run);
    // Half-way through the paced run the source is near frame 100: frame 170 is still ahead.
    std::thread::sleep(Duration::from_secs_f64(0.5 * FRAMES as f64 / FPS));
    std::fs::write(&victim, &original[..original.len() / 2]).unwrap();
    let o = child.wait_with_output().unwrap();
    assert_failed_cleanly(&o, 2, &["frame.000170.exr"], "truncated frame");
    let written = outputs(&d.join("out")).len() as u64;
    assert!(
        (1..STEPS).contains(&written),
        "frames before the damage were written: {written}"
    );
    std::fs::write(&victim, &original).unwrap();
    resume(&run, "frame restored");
    assert_identical(&outputs(&d.join("out")), &want, "frame restored");
}
