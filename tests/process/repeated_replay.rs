//! `[source] repeat` (a long run from a short recording, for soak tests and latency
//! percentiles): the replay continues the capture's indices and timestamps across each pass, so
//! the demuxer sees one unbroken stream, and a `relume process` run makes `repeat` times the
//! steps, with balanced accounting; a bad count is a run-file error naming the key.

use relume::process::{build_and_run, Overrides, RunFile};
use relume_pipeline::image::BufferPool;
use relume_pipeline::recording::{write_cycling, Recording, ReplayForm};
use relume_pipeline::source::{ReplaySource, Source};
use std::sync::Arc;

fn conditions() -> Vec<String> {
    let stage = relume::stage::load_stage("ls253").unwrap();
    let set = relume::sim::conditions::SetSpec::load("9+11")
        .unwrap()
        .build(&stage);
    set.conditions.iter().map(|c| c.name.clone()).collect()
}

#[test]
fn repeated_replay_continues_indices_and_timestamps_across_passes() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("rec");
    let names = conditions();
    let n = names.len();
    write_cycling(&rec, (8, 4), names, 2).unwrap();
    let rec = Arc::new(Recording::open(&rec).unwrap());
    let fps = rec.manifest().fps;
    let mut src = ReplaySource::new(rec.clone(), ReplayForm::Fast, BufferPool::new(8)).repeat(3);
    let mut got = Vec::new();
    while let Some((meta, frame)) = src.next_frame().unwrap() {
        got.push((meta, frame.data().to_vec()));
    }
    assert_eq!(got.len(), 3 * 2 * n, "three passes of the recording");
    for (k, (meta, data)) in got.iter().enumerate() {
        assert_eq!(meta.index, k as u64, "indices continue across passes");
        // The recording's timestamps are k / fps; each pass adds its span plus one period, so
        // the continued stream is k / fps too (to rounding of the sums).
        assert!(
            (meta.timestamp - k as f64 / fps).abs() < 1e-9,
            "frame {k} at {} s",
            meta.timestamp
        );
        assert_eq!(meta.label, got[k % (2 * n)].0.label, "the schedule repeats");
        assert_eq!(data, &got[k % (2 * n)].1, "the same samples each pass");
    }
}

fn run(
    dir: &std::path::Path,
    repeat: &str,
    mode: &str,
) -> anyhow::Result<relume::process::RunOutcome> {
    let rec = dir.join("rec");
    if !rec.exists() {
        write_cycling(&rec, (16, 8), conditions(), 3).unwrap();
    }
    let rf = dir.join("run.toml");
    std::fs::write(
        &rf,
        format!(
            "[source]\nrecording = {rec:?}\nform = \"fast\"\n{repeat}\n[basis]\nstage = \"ls253\"\nconditions = \"9+11\"\n[demux]\nmode = \"{mode}\"\n[env]\nspin_deg_per_s = 30.0\n[output]\nsink = \"y4m:{}\"\n",
            dir.join("o.y4m").display()
        ),
    )?;
    let file = RunFile::load(&rf)?;
    build_and_run(file, &rf, &Overrides::default(), Default::default())
}

#[test]
fn a_repeated_run_makes_repeat_times_the_steps_and_balances() {
    let dir = tempfile::tempdir().unwrap();
    for mode in ["block", "sliding"] {
        let once = run(dir.path(), "", mode).unwrap();
        let thrice = run(dir.path(), "repeat = 3", mode).unwrap();
        once.summary.check_accounting().unwrap();
        thrice.summary.check_accounting().unwrap();
        let (a, b) = (once.summary.output_frames, thrice.summary.output_frames);
        match mode {
            // Block steps: one per cycle, and the passes hold 3 times the cycles.
            "block" => assert_eq!(b, 3 * a, "{mode}: {a} steps once, {b} with repeat = 3"),
            // Sliding steps: one per frame once the first cycle is in, so 3·len − (N − 1)
            // against len − (N − 1): the seams make no extra first cycle.
            _ => {
                let n = conditions().len() as u64;
                let len = 3 * n;
                assert_eq!(a, len - (n - 1));
                assert_eq!(b, 3 * len - (n - 1), "{mode}: no gap at the seams");
            }
        }
    }
    for bad in ["repeat = 0", "repeat = 2000000"] {
        let Err(e) = run(dir.path(), bad, "block") else {
            panic!("{bad} was accepted");
        };
        let msg = format!("{e:#}");
        assert!(msg.contains("source.repeat"), "{bad}: {msg}");
    }
}
