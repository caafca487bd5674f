//! A GenICam camera over real GigE Vision. `relume-fake-gige` (Aravis's fake GigE Vision camera
//! with a relume capture's frames in its buffers) serves a head on ls253, 9+11, a tracking frame
//! every 21 frames, as a Mono16 or BayerRG16 sensor on 127.0.0.1; `relume process` reads it live
//! with `[source] genicam` and the schedule in the run file, and relights. The same codes written
//! as a 16-bit PNG sequence are relit offline; every relit frame of the live run must equal the
//! offline run's frame of the same step, bit for bit, with every camera frame delivered and the
//! accounting balanced.
//!
//! Each test runs itself again inside a network namespace of its own with only loopback up
//! (`unshare --net`, then `ip link set lo up`), so GigE Vision discovery never leaves the machine.
//! They need Aravis and root (`needs aravis`); `.ci/run` builds `--features genicam` and runs them
//! with `--ignored needs_aravis`.

use super::studio_captures::{take, CYCLES, FPS, SCALE, SET, STAGE, TRACKING};
use std::path::Path;
use std::process::{Child, Command};
use std::time::{Duration, Instant};

/// [`relume_genicam::netns::in_private_network`] for a test of this module.
fn in_private_network(name: &str) -> bool {
    relume_genicam::netns::in_private_network(&format!("genicam_live::{name}"))
}

/// The fake camera, killed when dropped.
struct Camera(Child);

impl Drop for Camera {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Starts `relume-fake-gige` serving the take as `format`, writing the same codes to `seq`.
fn serve(dir: &Path, format: &str, lost_ratio: f64, seq: &Path) -> Camera {
    serve_on(dir, format, lost_ratio, seq, 1000)
}

/// [`serve`] on a declared link of `link_mbps` Mbit/s.
fn serve_on(dir: &Path, format: &str, lost_ratio: f64, seq: &Path, link_mbps: u32) -> Camera {
    let ready = dir.join(format!("{format}.ready"));
    let child = Command::new(env!("CARGO_BIN_EXE_relume-fake-gige"))
        .arg(&take().rec)
        .args(["--format", format, "--white", &SCALE.to_string()])
        .args(["--lost-ratio", &lost_ratio.to_string()])
        .args(["--link-mbps", &link_mbps.to_string()])
        .arg("--write-sequence")
        .arg(seq)
        .arg("--ready")
        .arg(&ready)
        .spawn()
        .unwrap();
    let cam = Camera(child);
    let t = Instant::now();
    while !ready.exists() {
        assert!(
            t.elapsed() < Duration::from_secs(30),
            "the fake camera did not start"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    cam
}

/// Runs `relume process` on `source` (lines of `[source]`, then any tables) into `out`; returns
/// stderr and the written frames (file name, samples) in step order.
fn process(
    dir: &Path,
    name: &str,
    source: &str,
    camera: &str,
) -> (String, Vec<(String, Vec<f32>)>) {
    process_with(dir, name, source, camera, "")
}

fn process_with(
    dir: &Path,
    name: &str,
    source: &str,
    camera: &str,
    tables: &str,
) -> (String, Vec<(String, Vec<f32>)>) {
    let out = dir.join(format!("out-{name}"));
    let rf = dir.join(format!("{name}.toml"));
    std::fs::write(
        &rf,
        format!(
            "[source]\n{source}\n[camera]\nscale = {SCALE:?}\n{camera}\n[basis]\nstage = \"{STAGE}\"\nconditions = \"{SET}\"\n[demux]\nphase = \"tracking\"\n{tables}\n[output]\nsink = \"exr:{}\"\n",
            out.display()
        ),
    )
    .unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_relume"))
        .arg("process")
        .arg(&rf)
        .output()
        .unwrap();
    let log = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(o.status.success(), "{name}: relume process failed:\n{log}");
    let mut files: Vec<_> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    let frames = files
        .iter()
        .map(|f| {
            let img = exr::prelude::read_all_flat_layers_from_file(f).unwrap();
            let px = img.layer_data[0]
                .channel_data
                .list
                .iter()
                .flat_map(|c| c.sample_data.values_as_f32())
                .collect();
            (f.file_name().unwrap().to_string_lossy().into_owned(), px)
        })
        .collect();
    (log, frames)
}

/// A summary line's number before `word` (`frames: 84 in = … + 0 dropped …`).
fn number_before(log: &str, line: &str, word: &str) -> u64 {
    let l = log
        .lines()
        .find(|l| l.starts_with(line))
        .unwrap_or_else(|| panic!("no `{line}` line in:\n{log}"));
    let w: Vec<&str> = l.split_whitespace().collect();
    let i = w.iter().position(|&x| x == word).unwrap();
    w[i - 1].trim_end_matches(',').parse().unwrap()
}

fn live_source(format: &str, frames: u64, extra: &str) -> String {
    format!(
        "genicam = \"127.0.0.1\"\nfps = {FPS:?}\ntracking_period = {TRACKING}\nframes = {frames}\ntimeout_s = 3.0\n{extra}\n[source.features]\nPixelFormat = \"{format}\"\nAcquisitionFrameRate = 100.0\n"
    )
}

fn offline_source(seq: &Path) -> String {
    format!(
        "sequence = {:?}\nfps = {FPS:?}\ntracking_period = {TRACKING}",
        seq.join("cam.%06d.png")
    )
}

fn live_equals_offline(format: &str, bayer: &str) {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let seq = d.join("seq");
    let frames = CYCLES * u64::from(TRACKING);
    let _cam = serve(d, format, 0.0, &seq);
    let (live_log, live) = process(d, "live", &live_source(format, frames, ""), "");
    let (off_log, offline) = process(d, "offline", &offline_source(&seq), bayer);
    assert_eq!(
        number_before(&live_log, "frames:", "in"),
        frames,
        "every camera frame arrives:\n{live_log}"
    );
    assert_eq!(
        number_before(&live_log, "frames:", "dropped"),
        0,
        "{live_log}"
    );
    assert!(
        live_log.contains("camera: incomplete 0, timed out 0, failed 0, underruns 0, id gaps 0"),
        "the capture line counts no loss of any kind:\n{live_log}"
    );
    assert!(!live.is_empty(), "steps were written:\n{live_log}");
    assert_eq!(
        live.len(),
        offline.len(),
        "as many steps live as offline:\n{live_log}\n{off_log}"
    );
    for ((name, a), (off, b)) in live.iter().zip(&offline) {
        assert_eq!(name, off, "the same steps");
        let wrong = a.iter().zip(b).filter(|(x, y)| x != y).count();
        assert_eq!(
            wrong,
            0,
            "{format}: {name}: {wrong} of {} samples differ",
            a.len()
        );
    }
}

/// The `camera:` counts on the capture line, by kind.
fn camera_counts(log: &str) -> Vec<(String, u64)> {
    let line = log
        .lines()
        .find(|l| l.starts_with("capture:"))
        .unwrap_or_else(|| panic!("no capture line in:\n{log}"));
    let part = line
        .split("camera: ")
        .nth(1)
        .unwrap()
        .split(';')
        .next()
        .unwrap();
    part.split(", ")
        .map(|kv| {
            let (k, v) = kv.rsplit_once(' ').unwrap();
            (k.to_string(), v.parse().unwrap())
        })
        .collect()
}

#[test]
#[ignore = "needs aravis (libaravis-dev, --features genicam) and root for a network namespace"]
fn lost_packets_are_counted_the_lock_reacquires_and_written_frames_still_match_needs_aravis() {
    if !in_private_network(
        "lost_packets_are_counted_the_lock_reacquires_and_written_frames_still_match_needs_aravis",
    ) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let seq = d.join("seq");
    // Ten passes of the 84-frame take; 0.5% of packets lost and none resent, so about 2% of the
    // frames (four packets each) arrive incomplete, and about a third of the 21-frame steps.
    let frames = 10 * CYCLES * u64::from(TRACKING);
    let _cam = serve(d, "Mono16", 0.005, &seq);
    // The paper's fit has no calibration, so a step's frame depends on its photographs alone
    // (the joint fit calibrates a camera on its first whole step, which loss can move).
    let fit = "[fit]\nmethod = \"paper\"";
    let (live_log, live) = process_with(
        d,
        "live",
        &live_source("Mono16", frames, "packet_resend = false"),
        "",
        fit,
    );
    let delivered = number_before(&live_log, "frames:", "in");
    let counts = camera_counts(&live_log);
    let lost: u64 = counts
        .iter()
        .filter(|(k, _)| !k.contains("packets"))
        .map(|(_, v)| v)
        .sum();
    assert!(lost > 0, "packet loss lost frames:\n{live_log}");
    // Every frame the camera sent is delivered or counted lost under one kind.
    assert_eq!(delivered + lost, frames, "{counts:?}\n{live_log}");
    assert!(
        counts.iter().any(|(k, v)| k == "missing packets" && *v > 0),
        "missing packets counted: {counts:?}"
    );
    // The offline run on the same codes, the take repeated as the camera served it.
    let reps = frames / (CYCLES * u64::from(TRACKING));
    let all = d.join("all");
    std::fs::create_dir_all(&all).unwrap();
    for k in 0..frames {
        let src = seq.join(format!("cam.{:06}.png", k % (CYCLES * u64::from(TRACKING))));
        std::fs::copy(src, all.join(format!("cam.{k:06}.png"))).unwrap();
    }
    assert_eq!(reps, 10);
    let (_, offline) = process_with(d, "offline", &offline_source(&all), "", fit);
    // The lock holds or re-acquires across the losses: steps are written in the run's last
    // quarter (all ten of its steps lost would take a loss in each, about 0.35^10 = 3e-5).
    let late = &offline[3 * offline.len() / 4].0;
    assert!(
        live.iter().any(|(n, _)| n >= late),
        "no step written from {late} on: {} of {} steps written\n{live_log}",
        live.len(),
        offline.len()
    );
    for (name, a) in &live {
        let (_, b) = offline
            .iter()
            .find(|(n, _)| n == name)
            .unwrap_or_else(|| panic!("{name}: written live, not offline"));
        let wrong = a.iter().zip(b).filter(|(x, y)| x != y).count();
        assert_eq!(wrong, 0, "{name}: {wrong} of {} samples differ", a.len());
    }
}

#[test]
#[ignore = "needs aravis (libaravis-dev, --features genicam) and root for a network namespace"]
fn mono16_over_gige_relights_as_the_same_frames_offline_needs_aravis() {
    if in_private_network("mono16_over_gige_relights_as_the_same_frames_offline_needs_aravis") {
        live_equals_offline("Mono16", "");
    }
}

#[test]
#[ignore = "needs aravis (libaravis-dev, --features genicam) and root for a network namespace"]
fn bayer_rg16_over_gige_relights_as_the_same_frames_offline_needs_aravis() {
    if in_private_network("bayer_rg16_over_gige_relights_as_the_same_frames_offline_needs_aravis") {
        live_equals_offline("BayerRG16", "bayer = \"rggb\"");
    }
}

#[test]
#[ignore = "needs aravis (libaravis-dev, --features genicam) and root for a network namespace"]
fn a_camera_unplugged_mid_run_ends_it_non_zero_with_a_summary_needs_aravis() {
    if !in_private_network(
        "a_camera_unplugged_mid_run_ends_it_non_zero_with_a_summary_needs_aravis",
    ) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let cam = serve(d, "Mono16", 0.0, &d.join("seq"));
    let out = d.join("out");
    let rf = d.join("live.toml");
    let source = live_source("Mono16", 1_000_000, "").replace("timeout_s = 3.0", "timeout_s = 2.0");
    std::fs::write(
        &rf,
        format!(
            "[source]\n{source}\n[camera]\nscale = {SCALE:?}\n[basis]\nstage = \"{STAGE}\"\nconditions = \"{SET}\"\n[demux]\nphase = \"tracking\"\n[output]\nsink = \"exr:{}\"\n",
            out.display()
        ),
    )
    .unwrap();
    let child = Command::new(env!("CARGO_BIN_EXE_relume"))
        .arg("process")
        .arg(&rf)
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let written = || std::fs::read_dir(&out).map_or(0, |r| r.count());
    let t = Instant::now();
    while written() < 4 {
        assert!(t.elapsed() < Duration::from_secs(30), "no steps written");
        std::thread::sleep(Duration::from_millis(50));
    }
    drop(cam); // the camera is unplugged
    let o = child.wait_with_output().unwrap();
    let log = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "a lost camera fails the run:\n{log}");
    assert!(log.contains("stopped answering"), "{log}");
    // The error's summary: `steps: S time steps, W written, K skipped (stopped early)`.
    let steps = log
        .lines()
        .find(|l| l.starts_with("steps:") && l.contains("written"))
        .unwrap_or_else(|| panic!("a summary of what was written:\n{log}"));
    let w: Vec<&str> = steps.split_whitespace().collect();
    let at = w.iter().position(|&x| x.starts_with("written")).unwrap();
    let n: usize = w[at - 1].parse().unwrap();
    assert_eq!(n, written(), "the summary counts the files written:\n{log}");
}

#[test]
#[ignore = "needs aravis (libaravis-dev, --features genicam) and root for a network namespace"]
fn bad_camera_settings_stop_before_the_first_frame_naming_the_feature_needs_aravis() {
    if !in_private_network(
        "bad_camera_settings_stop_before_the_first_frame_naming_the_feature_needs_aravis",
    ) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // A declared 1 Mbit/s link: 32×32 Mono16 (2 KiB) frames at 100 fps need 1.6 Mbit/s.
    let _cam = serve_on(d, "Mono16", 0.0, &d.join("seq"), 1);
    // `relume probe --cameras` finds the camera by GigE Vision discovery on this loopback.
    let o = Command::new(env!("CARGO_BIN_EXE_relume"))
        .args(["probe", "--cameras"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let listed = String::from_utf8_lossy(&o.stdout);
    assert!(
        listed.contains("GigEVision") && listed.contains("127.0.0.1"),
        "probe --cameras lists the fake camera:\n{listed}"
    );
    let cases: [(&str, &str, &[&str]); 5] = [
        (
            "genicam = \"NoSuchCamera-4711\"\nfps = 240.0\ntracking_period = 21\n",
            "",
            &["NoSuchCamera-4711", "probe --cameras"],
        ),
        (
            "genicam = \"127.0.0.1\"\nfps = 240.0\ntracking_period = 21\n",
            "[source.features]\nPixelFormat = \"YUV422_8\"\n",
            &["PixelFormat", "offers", "Mono16"],
        ),
        (
            "genicam = \"127.0.0.1\"\nfps = 240.0\ntracking_period = 21\n",
            "[source.features]\nExposureTimeAbs = 1.0e12\n",
            &["ExposureTimeAbs", "outside the camera's range"],
        ),
        (
            "genicam = \"127.0.0.1\"\nfps = 240.0\ntracking_period = 21\n",
            "[source.features]\nAcquisitionFrameRate = 1.0e9\n",
            &["AcquisitionFrameRate", "outside the camera's range"],
        ),
        (
            "genicam = \"127.0.0.1\"\nfps = 240.0\ntracking_period = 21\n",
            "[source.features]\nPixelFormat = \"Mono16\"\nAcquisitionFrameRate = 100.0\n",
            &[
                "AcquisitionFrameRate",
                "more than the link's 1.0 Mbit/s",
                "GevLinkSpeed",
            ],
        ),
    ];
    for (source, features, want) in cases {
        // A limit, should a case be wrongly accepted: the test then fails instead of hanging.
        let source = format!("{source}frames = 50\ntimeout_s = 2.0\n");
        let rf = d.join("bad.toml");
        std::fs::write(
            &rf,
            format!(
                "[source]\n{source}{features}[basis]\nstage = \"{STAGE}\"\nconditions = \"{SET}\"\n[demux]\nphase = \"tracking\"\n[output]\nsink = \"exr:{}\"\n",
                d.join("never").display()
            ),
        )
        .unwrap();
        let o = Command::new(env!("CARGO_BIN_EXE_relume"))
            .arg("process")
            .arg(&rf)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{features}: refused:\n{err}");
        let line = err
            .lines()
            .find(|l| l.starts_with("Error"))
            .unwrap_or_else(|| panic!("an error line:\n{err}"));
        for w in want {
            assert!(
                line.contains(w),
                "{features}: `{w}` in the error line: {line}"
            );
        }
        assert!(
            !d.join("never").exists(),
            "nothing written before the error"
        );
    }
}
