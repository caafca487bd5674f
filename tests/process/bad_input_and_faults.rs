//! Bad input and faults: broken files, run files with unknown keys or out-of-range values,
//! sinks whose output disappears or whose disk is full, and SIGINT / SIGTERM sent to the real
//! `relume process` binary mid-run. Each case must give a clear error naming the file, frame or
//! field, never a panic, nothing half-written, and a run summary whose accounting equations hold
//! (`input = used + dropped + rejected`, `output = time steps − skipped`).
//!
//! The stream faults of the demuxer and runtime (reorder, duplicate, drop, stall, slow or failing
//! sinks, stop flag) are covered in `pipeline/tests/run.rs` and `pipeline/tests/demux.rs`; see
//! `tests/HARD_CASES.md`.

use half::f16;
use relume::envmap::io::{self as emio, EnvError, LoadOptions};
use relume::envmap::EnvMap;
use relume::process::RunFile;
use relume_pipeline::recording::schedule_label;
use relume_pipeline::sink::{open_sink, Display8, ExrSequenceSink};
use relume_pipeline::source::{FnSource, SourceInfo};
use relume_pipeline::{
    run, BasisSet, BoxError, DemuxConfig, Fault, FaultySource, FrameMeta, Image, Layout,
    OutputFrame, RunConfig, RunError, RunSummary, Sink, SinkError, StepOutput, StepProcessor,
};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::time::{Duration, Instant};

// ---------------------------------------------------------------------------------------------
// Files.

fn small_exr(dir: &Path) -> PathBuf {
    let m = EnvMap::from_fn(32, 16, |d| [1.0 + d.y as f32, 0.5, 0.25]);
    let p = dir.join("small.exr");
    emio::write_exr(&p, &m, true).unwrap();
    p
}

/// Byte offset of the one-byte value of the `compression` attribute.
fn compression_offset(b: &[u8]) -> usize {
    let key = b"compression\0compression\0\x01\0\0\0";
    b.windows(key.len())
        .position(|w| w == key)
        .expect("compression attribute")
        + key.len()
}

/// A ZIP file relabelled as DWAA (8) or DWAB (9): the DCT decoder gets data it cannot parse. The
/// loader must fail naming the file, or (if the decoder accepts the bytes) give finite,
/// non-negative pixels: never a panic. (Real DWAB data: `core::envmap_files::dwab_original_matches_its_zip_copy`.)
#[test]
fn dwaa_and_dwab_labels_on_zip_data_fail_cleanly() {
    let dir = tempfile::tempdir().unwrap();
    let good = std::fs::read(small_exr(dir.path())).unwrap();
    let at = compression_offset(&good);
    for (id, name) in [(8u8, "dwaa"), (9, "dwab")] {
        let mut b = good.clone();
        b[at] = id;
        let p = dir.path().join(format!("relabelled_{name}.exr"));
        std::fs::write(&p, &b).unwrap();
        match emio::load(&p, &LoadOptions::default()) {
            Err(e) => {
                assert!(
                    matches!(e, EnvError::Invalid { .. } | EnvError::Unsupported { .. }),
                    "{name}: {e:?}"
                );
                assert!(e.to_string().contains(&*p.to_string_lossy()), "{e}");
                eprintln!("{name}: {e}");
            }
            Ok((m, rep)) => {
                assert_eq!(rep.compression.as_deref(), Some(name));
                eprintln!("{name}: decoded to a finite map");
                assert!(m
                    .pixels()
                    .iter()
                    .flatten()
                    .all(|v| v.is_finite() && *v >= 0.0));
            }
        }
    }
}

/// The smallest maps as files: 2×1 and 4×2 load; 1×1 is not 2:1 and says so (it loads with
/// `any_aspect`); an all-zero map loads as zeros.
#[test]
fn tiny_em_files_load_or_name_the_aspect_ratio() {
    let dir = tempfile::tempdir().unwrap();
    for (w, h) in [(2usize, 1usize), (4, 2), (1, 1)] {
        for half in [true, false] {
            let m = EnvMap::from_pixels(w, h, (0..w * h).map(|i| [i as f32, 0.0, 1.0]).collect());
            let p = dir.path().join(format!("m{w}x{h}_{half}.exr"));
            emio::write_exr(&p, &m, half).unwrap();
            match emio::load(&p, &LoadOptions::default()) {
                Ok((got, _)) if w == 2 * h => assert_eq!(got, m, "{w}x{h}"),
                Ok(_) => panic!("{w}x{h} is not 2:1 and must be refused"),
                Err(EnvError::AspectRatio {
                    width: 1,
                    height: 1,
                    ..
                }) if w == 1 => {
                    let (got, _) = emio::load(
                        &p,
                        &LoadOptions {
                            any_aspect: true,
                            ..Default::default()
                        },
                    )
                    .unwrap();
                    assert_eq!(got, m);
                }
                Err(e) => panic!("{w}x{h}: {e}"),
            }
        }
    }
    let p = dir.path().join("zeros.exr");
    emio::write_exr(&p, &EnvMap::black(64, 32), true).unwrap();
    let (z, rep) = emio::load(&p, &LoadOptions::default()).unwrap();
    assert!(z.pixels().iter().flatten().all(|v| *v == 0.0));
    assert_eq!((rep.negatives_clamped, rep.non_finite_replaced), (0, 0));
}

/// A run file: the smallest valid one, then one broken field at a time.
const RUN_OK: &str = r#"
[source]
recording = "rec"
[basis]
stage = "ls253"
conditions = "9+11"
"#;

fn load_run(dir: &Path, name: &str, text: &str) -> anyhow::Result<RunFile> {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    Ok(RunFile::load(&p)?)
}

#[test]
fn run_files_with_unknown_keys_or_out_of_range_values_name_the_field() {
    let dir = tempfile::tempdir().unwrap();
    let r = load_run(dir.path(), "ok.toml", RUN_OK).unwrap();
    assert_eq!(r.source.recording.unwrap(), dir.path().join("rec"));
    let cases: &[(&str, &str, &[&str])] = &[
        ("unknown top-level table", "[extra]\nx = 1\n", &["extra"]),
        (
            "unknown key in [fit]",
            "[fit]\nlamda = 1.0\n",
            &["lamda", "lambda"],
        ),
        (
            "unknown key in [output]",
            "[output]\nsinks = \"y4m:-\"\n",
            &["sinks"],
        ),
        ("negative lambda", "[fit]\nlambda = -1.0\n", &["fit.lambda"]),
        ("infinite lambda", "[fit]\nlambda = inf\n", &["fit.lambda"]),
        ("NaN lambda", "[fit]\nlambda = nan\n", &["fit.lambda"]),
        ("zero w_max", "[fit]\nw_max = 0.0\n", &["fit.w_max"]),
        (
            "odd work width",
            "[fit]\nwork_width = 33\n",
            &["fit.work_width"],
        ),
        (
            "huge work width",
            "[fit]\nwork_width = 100000\n",
            &["fit.work_width"],
        ),
        (
            "negative work width",
            "[fit]\nwork_width = -2\n",
            &["work_width"],
        ),
        (
            "unknown objective",
            "[fit]\nobjective = \"specular\"\n",
            &["fit.objective"],
        ),
        (
            "unknown temporal",
            "[fit]\ntemporal = \"kalman\"\n",
            &["fit.temporal"],
        ),
        (
            "zero workers",
            "[output]\nworkers = 0\n",
            &["output.workers"],
        ),
        (
            "queue too long",
            "[output]\nqueue = 5000\n",
            &["output.queue"],
        ),
        (
            "unknown run mode",
            "[output]\nmode = \"fast\"\n",
            &["output.mode"],
        ),
        (
            "smoother in a live run",
            "[output]\nmode = \"live\"\n[fit]\ntemporal = \"smoother\"\n",
            &["fit.temporal"],
        ),
        (
            "unknown demux mode",
            "[demux]\nmode = \"interleaved\"\n",
            &["demux.mode"],
        ),
        (
            "unknown gap policy",
            "[demux]\npolicy = \"guess\"\n",
            &["demux.policy"],
        ),
        (
            "unknown phase source",
            "[demux]\nphase = \"magic\"\n",
            &["demux.phase"],
        ),
        ("unknown replay form", "[source.x]\n", &["x"]),
        (
            "unknown non-finite policy",
            "[env]\nnon_finite = \"clamp\"\n",
            &["clamp"],
        ),
        (
            "file and sequence",
            "[env]\nfile = \"a.exr\"\nsequence = [{ t = 0.0, file = \"b.exr\" }]\n",
            &["env.file"],
        ),
        ("NaN yaw", "[env]\nyaw_deg = nan\n", &["env.yaw_deg"]),
        ("infinite spin", "[env]\nspin_deg_per_s = inf\n", &["env.spin_deg_per_s"]),
        ("spin too fast", "[env]\nspin_deg_per_s = 1e12\n", &["env.spin_deg_per_s"]),
        (
            "NaN Euler angle in a key",
            "[env]\nrotation = [{ t = 0.0, yaw_deg = 0.0 }, { t = 1.0, euler_deg = [nan, 0.0, 0.0] }]\n",
            &["env.rotation", "key 1"],
        ),
        (
            "infinite axis angle",
            "[env]\nrotation = [{ t = 0.0, axis = [0.0, 1.0, 0.0], angle_deg = inf }]\n",
            &["env.rotation", "key 0"],
        ),
        ("NaN key time", "[env]\nrotation = [{ t = nan }]\n", &["env.rotation"]),
        (
            "infinite sequence time",
            "[env]\nsequence = [{ t = inf, file = \"a.exr\" }]\n",
            &["env.sequence", "entry 0"],
        ),
        ("NaN exposure", "[output]\nexposure = nan\n", &["output.exposure"]),
        ("wrong type", "[output]\nworkers = \"two\"\n", &["workers"]),
    ];
    for (what, extra, needles) in cases {
        let text = format!("{RUN_OK}{extra}");
        // TOML forbids redefining a table, so the broken tables are appended as new ones where the
        // base file does not have them; [source.x] is a sub-table of [source].
        let e = load_run(dir.path(), "bad.toml", &text)
            .map(|_| ())
            .expect_err(what);
        let msg = format!("{e:#}");
        assert!(
            msg.contains("bad.toml"),
            "{what}: does not name the file: {msg}"
        );
        for n in *needles {
            assert!(msg.contains(n), "{what}: does not name `{n}`: {msg}");
        }
    }
    // Missing file, empty file, syntax error, missing recording.
    let e = RunFile::load(&dir.path().join("nope.toml")).unwrap_err();
    assert!(format!("{e:#}").contains("nope.toml"), "{e:#}");
    for (name, text, needle) in [
        ("empty.toml", "", "source"),
        ("syntax.toml", "[source\nrecording = 1", "syntax.toml"),
        (
            "norec.toml",
            "[source]\n[basis]\nstage = \"ls253\"\nconditions = \"9+11\"\n",
            "source.recording",
        ),
    ] {
        let e = load_run(dir.path(), name, text).unwrap_err();
        let msg = format!("{e:#}");
        assert!(msg.contains(name) && msg.contains(needle), "{name}: {msg}");
    }
}

// ---------------------------------------------------------------------------------------------
// Sinks whose output goes away or whose disk is full.

const W: usize = 8;
const H: usize = 4;

fn frame(i: u64, n: usize) -> (FrameMeta, Image<f16>) {
    let label = schedule_label(i, n, None);
    let mut img = Image::<f16>::new(W, H, Layout::Planar);
    img.fill(f16::from_f32(0.1 + (i % 7) as f32 * 0.1));
    (
        FrameMeta {
            index: i,
            timestamp: i as f64 / 100.0,
            label,
        },
        img,
    )
}

fn source(
    n: usize,
    count: u64,
) -> FnSource<
    impl FnMut() -> Result<Option<(FrameMeta, Image<f16>)>, relume_pipeline::SourceError> + Send,
> {
    let info = SourceInfo {
        width: W,
        height: H,
        fps: 100.0,
        conditions: Some((0..n).map(|c| format!("c{c}")).collect()),
        tracking_period: None,
        labelled: true,
    };
    let mut i = 0u64;
    FnSource::new(info, move || {
        if i >= count {
            return Ok(None);
        }
        i += 1;
        Ok(Some(frame(i - 1, n)))
    })
}

struct Sum;
impl StepProcessor for Sum {
    fn process(&self, set: &BasisSet, out: &mut Image<f32>) -> Result<StepOutput, BoxError> {
        out.fill(set.step as f32 * 0.01 + 0.5);
        Ok(StepOutput::default())
    }
}

/// Runs `action` before the write of step `at`.
struct Sabotage<S> {
    inner: S,
    at: u64,
    action: Option<Box<dyn FnOnce() + Send>>,
}

impl<S: Sink> Sink for Sabotage<S> {
    fn write(&mut self, f: &OutputFrame<'_>) -> Result<(), SinkError> {
        if f.step == self.at {
            if let Some(a) = self.action.take() {
                a();
            }
        }
        self.inner.write(f)
    }
    fn finish(&mut self) -> Result<(), SinkError> {
        self.inner.finish()
    }
    fn completed_steps(&self) -> std::collections::BTreeSet<u64> {
        self.inner.completed_steps()
    }
}

fn ok(s: &RunSummary) {
    s.check_accounting()
        .unwrap_or_else(|e| panic!("{e}\n{s:#?}"));
}

fn assert_whole_exrs(dir: &Path) -> usize {
    let mut n = 0;
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        let name = p.file_name().unwrap().to_string_lossy().into_owned();
        assert!(
            !name.ends_with(".tmp") && !name.starts_with('.'),
            "left behind: {name}"
        );
        let (m, _) = emio::load(
            &p,
            &LoadOptions {
                any_aspect: true,
                ..Default::default()
            },
        )
        .unwrap_or_else(|e| panic!("{name} is not whole: {e}"));
        assert_eq!((m.width(), m.height()), (W, H));
        n += 1;
    }
    n
}

/// The EXR sink's directory is moved away mid-run (as root, a read-only directory would still be
/// writable, so the directory disappears instead): the run stops with a sink error naming the step
/// and the path, the frames written before are whole, and the accounting holds.
#[test]
fn exr_sink_directory_vanishing_mid_run_is_a_sink_error_naming_step_and_path() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out");
    let moved = tmp.path().join("moved");
    let exr = ExrSequenceSink::new(&out, "relit", 25.0).unwrap();
    let (o2, m2) = (out.clone(), moved.clone());
    let sink = Sabotage {
        inner: exr,
        at: 6,
        action: Some(Box::new(move || std::fs::rename(&o2, &m2).unwrap())),
    };
    let e = run(
        Box::new(source(2, 200)),
        DemuxConfig::new(2, None, 100.0),
        Arc::new(Sum),
        Box::new(sink),
        RunConfig::default(),
    )
    .unwrap_err();
    assert!(matches!(e, RunError::Sink { step: 6, .. }), "{e}");
    let msg = e.to_string();
    assert!(
        msg.contains("step 6") && msg.contains("relit.000006.exr"),
        "{msg}"
    );
    let s = e.summary().unwrap();
    ok(s);
    assert!(s.stopped_early);
    assert_eq!(s.output_frames, 6);
    assert_eq!(assert_whole_exrs(&moved), 6);
    assert!(!out.exists(), "nothing recreated the directory");
}

/// `y4m:/dev/full`: every write fails with ENOSPC. The first frame fails; the error names
/// `/dev/full` and step 0; the accounting holds and counts no frame as written. (Before the fix
/// the sink's 1 MiB buffer took 50 small frames, the error came only at the final flush, and the
/// summary counted 50 frames as written that never reached the device.)
#[test]
fn y4m_to_dev_full_is_a_disk_full_error_naming_the_device() {
    if !Path::new("/dev/full").exists() {
        eprintln!("no /dev/full here; skipped");
        return;
    }
    for spec in ["y4m:/dev/full", "y4m420:/dev/full"] {
        let sink = open_sink(spec, 50.0, Display8::default(), false).unwrap();
        let e = run(
            Box::new(source(2, 100)),
            DemuxConfig::new(2, None, 100.0),
            Arc::new(Sum),
            sink,
            RunConfig::default(),
        )
        .unwrap_err();
        let msg = format!("{e}");
        assert!(msg.contains("/dev/full"), "{spec}: {msg}");
        assert!(matches!(e, RunError::Sink { step: 0, .. }), "{spec}: {e:?}");
        let s = e.summary().unwrap();
        ok(s);
        assert_eq!(s.output_frames, 0, "{spec}");
    }
}

/// Disk full after a few frames, combined with each injected stream fault: the accounting holds in
/// every combination (the fault-only combinations are `pipeline/tests/run.rs`).
#[test]
fn accounting_holds_when_a_sink_dies_after_each_injected_fault() {
    let faults = [
        vec![],
        vec![Fault::Drop(3)],
        vec![Fault::DropHidden(5)],
        vec![Fault::Duplicate(4)],
        vec![Fault::SwapWithNext(2)],
        vec![Fault::Stall(6, Duration::from_millis(5))],
    ];
    for f in faults {
        let tmp = tempfile::tempdir().unwrap();
        let out = tmp.path().join("out");
        let exr = ExrSequenceSink::new(&out, "relit", 25.0).unwrap();
        let o2 = out.clone();
        let sink = Sabotage {
            inner: exr,
            at: 5,
            action: Some(Box::new(move || std::fs::remove_dir_all(&o2).unwrap())),
        };
        let src = FaultySource::new(source(3, 90), f.clone());
        let e = run(
            Box::new(src),
            DemuxConfig::new(3, None, 100.0),
            Arc::new(Sum),
            Box::new(sink),
            RunConfig::default(),
        )
        .unwrap_err();
        let s = e
            .summary()
            .unwrap_or_else(|| panic!("{f:?}: no summary: {e}"));
        s.check_accounting()
            .unwrap_or_else(|a| panic!("{f:?}: {a}\n{s:#?}"));
        assert!(matches!(e, RunError::Sink { step: 5, .. }), "{f:?}: {e}");
    }
}

// ---------------------------------------------------------------------------------------------
// The real binary.

const BIN: &str = env!("CARGO_BIN_EXE_relume");

const SCENE: &str = r#"
name = "tiny-sphere"
description = "a grey sphere seen by a 32x32 camera (bad_input_and_faults)"
[camera]
eye = [0.0, 0.0, 4.2]
target = [0.0, 0.0, 0.0]
fov_deg = 30.0
width = 32
height = 32
[materials.grey]
type = "lambert"
albedo = [0.8, 0.8, 0.8]
[[objects]]
name = "ball"
shape = { type = "sphere", radius = 1.0 }
material = "grey"
"#;

/// Captures a tiny recording with `relume capture` (once per test binary).
fn tiny_recording() -> &'static Path {
    use std::sync::OnceLock;
    static DIR: OnceLock<tempfile::TempDir> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let scene = dir.path().join("scene.toml");
        std::fs::write(&scene, SCENE).unwrap();
        let st = Command::new(BIN)
            .args(["capture", "--scene"])
            .arg(&scene)
            .args([
                "--stage",
                "ls253",
                "--conditions",
                "9+11",
                "--frames",
                "401",
                "--fps",
                "100",
                "--no-exr",
                "--out",
            ])
            .arg(dir.path().join("rec"))
            .output()
            .unwrap();
        assert!(
            st.status.success(),
            "capture failed: {}",
            String::from_utf8_lossy(&st.stderr)
        );
        dir
    })
    .path()
}

fn write_run(dir: &Path, sink: &str, realtime: bool) -> PathBuf {
    let rec = tiny_recording().join("rec");
    let p = dir.join("run.toml");
    std::fs::write(
        &p,
        format!(
            "[source]\nrecording = {rec:?}\nrealtime = {realtime}\n[basis]\nstage = \"ls253\"\nconditions = \"9+11\"\n\
             [fit]\nwork_width = 16\ntemporal = \"causal\"\n[output]\nsink = {sink:?}\nworkers = 1\n"
        ),
    )
    .unwrap();
    p
}

fn summary_json(stdout: &[u8]) -> serde_json::Value {
    let text = String::from_utf8_lossy(stdout);
    let line = text
        .lines()
        .last()
        .unwrap_or_else(|| panic!("no summary on stdout: {text}"));
    serde_json::from_str(line).unwrap_or_else(|e| panic!("{e}: {line}"))
}

fn check_json_accounting(v: &serde_json::Value) {
    let g = |k: &str| v[k].as_u64().unwrap_or_else(|| panic!("no `{k}` in {v}"));
    assert_eq!(
        g("input_frames"),
        g("used_frames") + g("dropped_frames") + g("rejected_frames"),
        "{v}"
    );
    assert_eq!(
        g("output_frames"),
        g("time_steps") - g("skipped_steps"),
        "{v}"
    );
}

/// The whole job end to end, no signal: 401 frames of the 20 conditions of `9+11` (9 SH patterns,
/// `Y_00` being the uniform light, and 11 lights) are 20 whole cycles and one frame: 20 steps
/// written, the trailing partial cycle skipped and its frame counted as dropped.
#[test]
fn relume_process_on_a_tiny_capture_writes_every_step() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out");
    let run = write_run(tmp.path(), &format!("exr:{}", out.display()), false);
    let o = Command::new(BIN)
        .arg("process")
        .arg(&run)
        .arg("--json")
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v = summary_json(&o.stdout);
    check_json_accounting(&v);
    assert_eq!(v["output_frames"], 20, "{v}");
    assert_eq!(v["skipped_steps"], 1, "{v}");
    assert_eq!(v["dropped_frames"], 1, "{v}");
    assert_eq!(v["stopped_early"], false);
    assert_eq!(dir_exrs(&out), 20);
}

fn dir_exrs(dir: &Path) -> usize {
    let mut n = 0;
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        let name = p.file_name().unwrap().to_string_lossy().into_owned();
        assert!(
            !name.ends_with(".tmp") && !name.starts_with('.'),
            "left behind: {name}"
        );
        let (m, _) = emio::load(
            &p,
            &LoadOptions {
                any_aspect: true,
                ..Default::default()
            },
        )
        .unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!((m.width(), m.height()), (32, 32), "{name}");
        assert!(m.pixels().iter().flatten().all(|v| v.is_finite()), "{name}");
        n += 1;
    }
    n
}

/// SIGINT and SIGTERM mid-run (real-time pacing, so the run takes 4 s): the process stops early
/// with its summary and exits 128 + the signal (130, 143), saying how many steps were written and
/// the command that resumes; the accounting holds, every frame on disk is whole, and the resume
/// command writes the rest.
#[test]
fn sigint_and_sigterm_mid_run_stop_cleanly_with_whole_frames_and_a_summary() {
    for sig in ["INT", "TERM"] {
        let tmp = tempfile::tempdir().unwrap();
        let out = tmp.path().join("out");
        let run = write_run(tmp.path(), &format!("exr:{}", out.display()), true);
        let child = Command::new(BIN)
            .arg("process")
            .arg(&run)
            .arg("--json")
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let t0 = Instant::now();
        // Wait for the second frame on disk, then signal.
        while std::fs::read_dir(&out).map_or(0, |d| d.count()) < 2 {
            assert!(
                t0.elapsed() < Duration::from_secs(60),
                "SIG{sig}: no output appeared"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
        let st = Command::new("kill")
            .arg(format!("-{sig}"))
            .arg(child.id().to_string())
            .status()
            .unwrap();
        assert!(st.success());
        let o = child.wait_with_output().unwrap();
        let stderr = String::from_utf8_lossy(&o.stderr);
        let want = if sig == "INT" { 130 } else { 143 };
        assert_eq!(
            o.status.code(),
            Some(want),
            "SIG{sig}: exit {:?}: {stderr}",
            o.status
        );
        let v = summary_json(&o.stdout);
        check_json_accounting(&v);
        assert_eq!(v["stopped_early"], true, "SIG{sig}: {v}");
        let written = v["output_frames"].as_u64().unwrap();
        assert!(written < 20, "SIG{sig}: the run was not cut short: {v}");
        assert_eq!(
            dir_exrs(&out) as u64,
            written,
            "SIG{sig}: files on disk = frames in the summary"
        );
        assert!(
            stderr.contains(&format!("after {written} of ")),
            "SIG{sig}: the message gives the steps written: {stderr}"
        );
        // The resume command, as printed, goes on from there and writes every step.
        let line = stderr
            .lines()
            .find_map(|l| l.split_once("resume with: ").map(|(_, c)| c.to_string()))
            .unwrap_or_else(|| panic!("SIG{sig}: no resume command: {stderr}"));
        let words: Vec<&str> = line.split_whitespace().collect();
        assert_eq!(words.last(), Some(&"--resume"), "SIG{sig}: {line}");
        let r = Command::new(words[0]).args(&words[1..]).output().unwrap();
        assert!(
            r.status.success(),
            "SIG{sig}: resume: {}",
            String::from_utf8_lossy(&r.stderr)
        );
        let v = summary_json(&r.stdout);
        check_json_accounting(&v);
        assert_eq!(v["stopped_early"], false, "SIG{sig}: resumed run: {v}");
        assert_eq!(
            v["step_skips"]["resumed"].as_u64(),
            Some(written),
            "SIG{sig}: {v}"
        );
        assert_eq!(
            dir_exrs(&out),
            20,
            "SIG{sig}: every step on disk after the resume"
        );
        eprintln!(
            "SIG{sig}: stopped after {written} of 20 steps in {:.2} s, resumed to 20",
            t0.elapsed().as_secs_f64()
        );
    }
}

/// The real binary with its output on a full disk: a non-zero exit whose message names the device,
/// and the summary on stderr.
#[test]
fn relume_process_into_dev_full_fails_naming_the_device() {
    if !Path::new("/dev/full").exists() {
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let run = write_run(tmp.path(), "y4m:/dev/full", false);
    let o = Command::new(BIN).arg("process").arg(&run).output().unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{stderr}");
    assert!(stderr.contains("/dev/full"), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(stderr.contains("frames: input"), "no summary: {stderr}");
}

/// `spin_deg_per_s = inf` in a run file made `relume process` panic ("capacity overflow": a key
/// every 90° of an infinite turn) and `yaw_deg = nan` ran to the end on a NaN rotation; both are
/// now refused by `RunFile::load`, naming the field, before anything is read or written.
#[test]
fn relume_process_with_non_finite_orientation_is_a_field_error_not_a_panic() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out");
    for (env, field) in [
        ("spin_deg_per_s = inf", "env.spin_deg_per_s"),
        ("yaw_deg = nan", "env.yaw_deg"),
    ] {
        let run = write_run(tmp.path(), &format!("exr:{}", out.display()), false);
        let text = std::fs::read_to_string(&run).unwrap();
        std::fs::write(&run, format!("{text}[env]\n{env}\n")).unwrap();
        let o = Command::new(BIN).arg("process").arg(&run).output().unwrap();
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{env}: {stderr}");
        assert!(!stderr.contains("panicked"), "{env}: {stderr}");
        assert!(
            stderr.contains(field) && stderr.contains("run.toml"),
            "{env}: {stderr}"
        );
        assert!(!out.exists(), "{env}: nothing written");
    }
}

/// A capture of zero frames (`relume capture --frames 0`) is a valid, empty recording: `relume
/// process` prints an all-zero, balanced summary, then exits non-zero saying the source delivered
/// no frame (a run that writes nothing fails with one line saying why). Before the first
/// fix it failed with "the source's frames are unlabelled; use PhaseSource::Tracking or
/// ::Signature", which was wrong for the file.
#[test]
fn relume_process_on_an_empty_capture_is_an_empty_run_not_a_label_error() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = tmp.path().join("scene.toml");
    std::fs::write(&scene, SCENE).unwrap();
    let rec = tmp.path().join("empty");
    let st = Command::new(BIN)
        .args(["capture", "--scene"])
        .arg(&scene)
        .args([
            "--stage",
            "ls253",
            "--conditions",
            "9+11",
            "--frames",
            "0",
            "--no-exr",
            "--out",
        ])
        .arg(&rec)
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    for temporal in ["causal", "smoother"] {
        let run = tmp.path().join("run.toml");
        std::fs::write(
            &run,
            format!(
                "[source]\nrecording = {rec:?}\n[basis]\nstage = \"ls253\"\nconditions = \"9+11\"\n\
                 [fit]\nwork_width = 8\ntemporal = \"{temporal}\"\n[output]\nsink = \"y4m:/dev/null\"\n"
            ),
        )
        .unwrap();
        let o = Command::new(BIN)
            .arg("process")
            .arg(&run)
            .arg("--json")
            .output()
            .unwrap();
        // A run that writes no frame exits non-zero with one line saying why (here:
        // the source delivered nothing, which is not a label error); the summary is still printed
        // and still balances.
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{temporal}: an empty run must fail");
        // The error line (warnings about the uncalibrated prior may come before it).
        let error = err.lines().find(|l| l.starts_with("Error:")).unwrap_or("");
        assert!(
            error.contains("no frame written: the source delivered no frame")
                && !error.contains("label"),
            "{temporal}: {err}"
        );
        let v = summary_json(&o.stdout);
        check_json_accounting(&v);
        assert_eq!(
            (v["input_frames"].as_u64(), v["output_frames"].as_u64()),
            (Some(0), Some(0)),
            "{v}"
        );
    }
}
