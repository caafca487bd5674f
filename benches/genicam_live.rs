//! Benchmark: a GenICam camera live at 1080p over real GigE Vision. Aravis's fake GigE Vision
//! camera (`relume_genicam::fake`) serves 1920×1080 Mono12 frames (12 bits in 16-bit words) whose
//! brightness follows the 9+11 schedule with a tracking frame every 21, on 127.0.0.1 inside a
//! private network namespace; `relume process` reads them with `[source] genicam` (tracking lock,
//! block demux, live mode, Y4M sink) and the summary gives the sustained input rate, the losses
//! by kind and the latency from a frame leaving Aravis's stream to its relit frame written
//! (median, p99, max). Beside each rate: the same frames as a paced replay of a recording, the
//! path a V4L2 camera's frames take after their driver (V4L2 itself needs a device; CI's qemu
//! guest has one, emulated, too slow to time). Needs root (the namespace) and
//! `--features genicam`: `cargo bench --bench genicam_live --features genicam`.

use relume::process::{build_and_run, Overrides, RunFile};
use relume_genicam::fake::{FakeFrames, FakeGige};
use relume_pipeline::frame::Label;
use relume_pipeline::recording::{write_synthetic, RecordingMeta};
use std::path::Path;

const W: usize = 1920;
const H: usize = 1080;
const PERIOD: u64 = 21;
/// Distinct frames served (two schedule periods), then again from the first.
const DISTINCT: u64 = 2 * PERIOD;
/// Seconds of capture per case.
const SECONDS: f64 = 8.0;

/// Frame `k`'s level (tracking frame and Y_00 all-on; SH patterns about half; lights dim) at
/// pixel `i`, in [0, 1].
fn value(k: u64, i: usize) -> f32 {
    let level = match k % PERIOD {
        0 | 1 => 0.9,
        2..=9 => 0.45,
        _ => 0.05,
    };
    level * (0.8 + 0.2 * ((i * 7 + k as usize * 13) % 100) as f32 / 100.0)
}

fn run(rf: &Path) -> relume::process::RunOutcome {
    let o = build_and_run(
        RunFile::load(rf).unwrap(),
        rf,
        &Overrides::default(),
        Default::default(),
    )
    .unwrap();
    o.summary.check_accounting().unwrap();
    o
}

fn row(path: &str, fps: f64, o: &relume::process::RunOutcome) {
    let s = &o.summary;
    let l = &s.metrics.latency;

    let lost = o
        .ingest
        .as_ref()
        .map(|i| {
            i.dropped
                .iter()
                .filter(|(k, v)| *v > 0 && !k.contains("resent"))
                .map(|(k, v)| format!("{k} {v}"))
                .collect::<Vec<_>>()
                .join(", ")
        })
        .unwrap_or_default();
    println!(
        "{path:<22} {fps:>6.0} | {:>8.1} {:>7} {:>6} | {:>8.1} {:>8.1} {:>8.1} | {}",
        s.metrics.input_fps,
        s.input_frames,
        s.output_frames,
        l.median_ms,
        l.p99_ms,
        l.max_ms,
        if lost.is_empty() { "none".into() } else { lost }
    );
}

/// The replay's frames: the camera's codes at 12 bits, as linear RGB (R = G = B), at `fps`.
fn record(dir: &Path, names: &[String], fps: f64) -> std::path::PathBuf {
    let rec = dir.join(format!("rec-{fps}"));
    let meta = RecordingMeta {
        width: W as u32,
        height: H as u32,
        fps,
        conditions: names.to_vec(),
        tracking_period: Some(PERIOD as u32),
        write_exr: false,
        write_fast: true,
    };
    let label = |k: u64| match k % PERIOD {
        0 => Label::Tracking,
        slot => Label::Condition(slot as u32 - 1),
    };
    write_synthetic(&rec, meta, DISTINCT, label, |k, i| {
        let code = ((value(k, i) * 65535.0).round() as u16 >> 4) as f32;
        code / 4095.0
    })
    .unwrap();
    rec
}

fn main() {
    if !relume_genicam::netns::inside() {
        // GigE Vision discovery broadcasts on every interface: keep it on a private loopback.
        let out = relume_genicam::netns::rerun(&[]);
        print!("{}", String::from_utf8_lossy(&out.stdout));
        if !out.status.success() {
            eprint!("{}", String::from_utf8_lossy(&out.stderr));
            println!("genicam_live: n/a (needs root for `unshare --net`, and Aravis)");
        }
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let frames: Vec<Vec<u16>> = (0..DISTINCT)
        .map(|k| {
            (0..W * H)
                .map(|i| (value(k, i) * 65535.0).round() as u16)
                .collect()
        })
        .collect();
    // The loopback has no link limit; the camera declares 100 Gbit/s so that relume's link check
    // (payload × rate against `GevLinkSpeed`) passes (a real gigabit link carries 1080p Mono12 in
    // 16-bit words at no more than 30 fps).
    let _cam = FakeGige::start_on_link(
        "127.0.0.1",
        "GV01",
        FakeFrames {
            width: W as u32,
            height: H as u32,
            frames,
        },
        0.0,
        100_000,
    )
    .unwrap();
    let stage = relume::stage::load_stage("ls253").unwrap();
    let set = relume::stage::SetSpec::load("9+11").unwrap().build(&stage);
    let names: Vec<String> = set.conditions.iter().map(|c| c.name.clone()).collect();
    println!("1080p live, source to written: Mono12 over GigE Vision (loopback, private namespace) against a paced replay of the same frames; 9+11 + tracking, block demux, tracking lock, live mode, Y4M, workers 2, queue 2");
    println!(
        "{:<22} {:>6} | {:>8} {:>7} {:>6} | {:>8} {:>8} {:>8} | lost",
        "path", "fps", "in fps", "in", "out", "p50 ms", "p99 ms", "max ms"
    );
    let tail = "[basis]\nstage = \"ls253\"\nconditions = \"9+11\"\n[demux]\nmode = \"block\"\nphase = \"tracking\"\n[fit]\nmethod = \"paper\"\n[output]\nmode = \"live\"\nworkers = 2\nqueue = 2\n";
    // The transport alone: the same camera read into f16 frames with nothing else running.
    for fps in [100.0, 200.0] {
        use relume_genicam::{FeatureValue, GenicamSettings, GenicamSource};
        use relume_pipeline::source::Source;
        let settings = GenicamSettings {
            features: vec![
                ("PixelFormat".into(), FeatureValue::Str("Mono12".into())),
                ("GevSCPSPacketSize".into(), FeatureValue::Int(8192)),
                ("AcquisitionFrameRate".into(), FeatureValue::Float(fps)),
            ],
            frames: Some((fps * 4.0) as u64),
            buffers: 32,
            ..GenicamSettings::new("127.0.0.1")
        };
        let schedule = relume_ingest::CaptureSchedule {
            fps: Some(fps),
            conditions: names.clone(),
            tracking_period: Some(PERIOD as u32),
        };
        let cam = relume_ingest::CameraSettings {
            white_level: Some(4095.0),
            ..Default::default()
        };
        let mut src = GenicamSource::open(
            settings,
            schedule,
            cam,
            relume_pipeline::image::BufferPool::new(8),
        )
        .unwrap();
        let t = std::time::Instant::now();
        let mut n = 0u64;
        while src.next_frame().unwrap().is_some() {
            n += 1;
        }
        let drops = src.drops().lock().unwrap().clone();
        println!(
            "{:<22} {fps:>6.0} | {:>8.1} {n:>7} {:>6} | {:>8} {:>8} {:>8} | {} frames lost",
            "transport only",
            n as f64 / t.elapsed().as_secs_f64(),
            "-",
            "-",
            "-",
            "-",
            drops.frames_lost()
        );
    }
    for fps in [50.0, 100.0, 200.0] {
        let frames = (fps * SECONDS) as u64;
        let out = dir.path().join("o.y4m");
        let rf = dir.path().join("gige.toml");
        std::fs::write(&rf, format!("[source]\ngenicam = \"127.0.0.1\"\nfps = {fps:?}\ntracking_period = {PERIOD}\nframes = {frames}\nbuffers = 32\n[source.features]\nPixelFormat = \"Mono12\"\nGevSCPSPacketSize = 8192\nAcquisitionFrameRate = {fps:?}\n[camera]\nwhite_level = 4095.0\n{tail}sink = \"y4m:{}\"\n", out.display())).unwrap();
        row("GenICam Mono12", fps, &run(&rf));
        let rec = record(dir.path(), &names, fps);
        let repeat = frames.div_ceil(DISTINCT);
        let rf = dir.path().join("replay.toml");
        std::fs::write(&rf, format!("[source]\nrecording = {rec:?}\nform = \"fast\"\nrealtime = true\nstrip_labels = true\nrepeat = {repeat}\n{tail}sink = \"y4m:{}\"\n", out.display())).unwrap();
        row("paced replay", fps, &run(&rf));
        std::fs::remove_dir_all(&rec).unwrap();
    }
}
