//! Benchmark: live latency, from a frame entering the source to its relit frame leaving
//! the sink, median and p99, at 256² and 1080p, on an idle machine and with both cores loaded by
//! two busy threads. The replay is paced at the capture rate (`realtime`), labels stripped, tracking
//! lock, block demux, live mode, Y4M sink. The recording (whole cycles) is replayed `repeat` times
//! (`[source] repeat`, indices and timestamps continuing), so each case writes up to 200–240 frames and
//! the p99 is a percentile, not the largest of a handful; the largest is printed beside it (it is
//! the first step after the lock, which waits out the lock window). Run:
//! `cargo bench --bench live_latency`.
//!
//! The bound live mode keeps (printed beside each measurement): a frame waits behind at most the
//! frame queue (`queue` frames, one frame period each, `1/fps`) and at most `queue + workers`
//! steps in flight, each holding a worker for at most one relight time `r` (the longest measured,
//! which includes extending the causal fit's chain), and the reorder buffer waits at most one more
//! `r` for an earlier step. A step's frames reach the assembler once the lock has confirmed their
//! phase: in steady state one frame after the cycle, right after a (re)lock the whole lock window of
//! two periods. So the latency of a written frame is at most `2T/fps` + `queue/fps` +
//! `(queue + workers) · r / workers + r` + the sink's longest write.
//! Offline mode has no such bound: it never drops, so latency grows with the backlog.

use relume::process::{build_and_run, Overrides, RunFile};
use relume_pipeline::frame::Label;
use relume_pipeline::recording::{write_synthetic, RecordingMeta};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// A recording of `cycles` cycles of 9+11 with a tracking frame every 21, whose frames' mean
/// brightness follows the schedule (all-on frames at 1, the others below) so the lock finds it.
fn record(dir: &std::path::Path, w: usize, h: usize, fps: f64, cycles: u64) -> std::path::PathBuf {
    let stage = relume::stage::load_stage("ls253").unwrap();
    let set = relume::stage::SetSpec::load("9+11").unwrap().build(&stage);
    let names: Vec<String> = set.conditions.iter().map(|c| c.name.clone()).collect();
    let rec = dir.join(format!("rec-{w}"));
    let t = 21u64;
    let meta = RecordingMeta {
        width: w as u32,
        height: h as u32,
        fps,
        conditions: names,
        tracking_period: Some(t as u32),
        write_exr: false,
        write_fast: true,
    };
    let label = |k: u64| match k % t {
        0 => Label::Tracking,
        slot => Label::Condition(slot as u32 - 1),
    };
    // Tracking frame and Y_00 (slot 1) all-on; SH patterns about half; local lights dim.
    let value = |k: u64, i: usize| {
        let level = match k % t {
            0 | 1 => 1.0,
            2..=9 => 0.5,
            _ => 0.05,
        };
        level * (0.8 + 0.2 * ((i * 7 + k as usize * 13) % 100) as f32 / 100.0)
    };
    write_synthetic(&rec, meta, cycles * t, label, value).unwrap();
    rec
}

fn main() {
    let dir = tempfile::tempdir().unwrap();
    println!("live latency, source to written (block demux, tracking lock, 9+11 + tracking, Y4M, workers 2, queue 2)");
    println!(
        "{:>9} {:>6} {:>7} | {:>9} {:>9} {:>9} {:>9} {:>7} {:>12} | {:>9} {:>6}",
        "size",
        "fps",
        "load",
        "median ms",
        "p99 ms",
        "max ms",
        "bound ms",
        "holds",
        "p99 frames",
        "written",
        "drops"
    );
    // Cycles recorded and passes replayed: 200 steps at 256², 240 at 1080p (24 s of capture).
    for (w, h, fps, cycles, repeat) in [
        (256usize, 256usize, 420.0, 40u64, 5u64),
        (1920, 1080, 210.0, 6, 40),
    ] {
        let rec = record(dir.path(), w, h, fps, cycles);
        for loaded in [false, true] {
            let stop = Arc::new(AtomicBool::new(false));
            let hogs: Vec<_> = (0..if loaded { 2 } else { 0 })
                .map(|_| {
                    let s = stop.clone();
                    std::thread::spawn(move || {
                        let mut x = 1u64;
                        while !s.load(Ordering::Relaxed) {
                            x = x.wrapping_mul(6364136223846793005).wrapping_add(1);
                        }
                        x
                    })
                })
                .collect();
            let rf = dir.path().join("run.toml");
            let out = dir.path().join("o.y4m");
            std::fs::write(&rf, format!("[source]\nrecording = {rec:?}\nform = \"fast\"\nrealtime = true\nstrip_labels = true\nrepeat = {repeat}\n[basis]\nstage = \"ls253\"\nconditions = \"9+11\"\n[demux]\nmode = \"block\"\nphase = \"tracking\"\n[env]\nspin_deg_per_s = 30.0\n[output]\nsink = \"y4m:{}\"\nmode = \"live\"\nworkers = 2\nqueue = 2\n", out.display())).unwrap();
            let o = build_and_run(
                RunFile::load(&rf).unwrap(),
                &rf,
                &Overrides::default(),
                Default::default(),
            )
            .unwrap();
            stop.store(true, Ordering::Relaxed);
            for h in hogs {
                let _ = h.join();
            }
            let s = &o.summary;
            o.summary.check_accounting().unwrap();
            let m = &s.metrics;
            let max = |name: &str| {
                m.stages
                    .iter()
                    .find(|st| st.name == name)
                    .map_or(0.0, |st| st.max_ms)
            };
            let (queue, workers, period) = (2.0, 2.0, 21.0);
            let r = max("relight");
            let bound = 2.0 * period / fps * 1e3
                + queue / fps * 1e3
                + (queue + workers) * r / workers
                + r
                + max("sink");
            let l = &m.latency;
            // The goal: p99 within 3 output frames (one block step per period of frames).
            let frame_ms = period / fps * 1e3;
            println!(
                "{:>9} {:>6} {:>7} | {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>7} {:>12.2} | {:>9} {:>6}",
                format!("{w}x{h}"),
                fps,
                if loaded { "2 hogs" } else { "idle" },
                l.median_ms,
                l.p99_ms,
                l.max_ms,
                bound,
                if l.p99_ms <= bound { "yes" } else { "NO" },
                l.p99_ms / frame_ms,
                s.output_frames,
                s.dropped_frames
            );
            let stages: Vec<String> = m
                .stages
                .iter()
                .map(|st| format!("{} {:.1}/{:.1} ms", st.name, st.mean_ms, st.max_ms))
                .collect();
            println!(
                "{:>26} stages, mean/max: {}; frame drops {:?}; step skips {:?}",
                "",
                stages.join(", "),
                s.frame_drops,
                s.step_skips
            );
        }
    }
}
