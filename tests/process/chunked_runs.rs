//! A recording split into K chunks by `relume plan` and run chunk by chunk gives the
//! same frames (bit-identical EXR pixel data and attribute values) and the same summed accounting
//! as one `relume process` run, for K = 1, 2, 4 and 7; also on an unlabelled stream with a lost
//! frame (the phase lock drops and re-acquires, steps are skipped), where chunks need more
//! warm-up. The plan is byte-for-byte deterministic, and a chunk rerun skips the steps on disk.
//! (The same on a real Slurm cluster: tools/slurm/ci-test.sh.)

use relume::process::chunk::{self, ChunkRecord, ChunkStatus, PlanOptions};
use relume::process::{build_and_run, Overrides, RunFile};
use relume::sim::capture::{write_capture, CaptureSpec};
use relume::sim::conditions::SetSpec;
use relume::sim::scene::Scene;
use relume_pipeline::run::{RunSummary, StopFlag};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

const STAGE: &str = "ls156";
const SET: &str = "4+6";
/// A tracking frame, then the 10 conditions.
const PERIOD: u32 = 11;

/// A 16x16 head capture of `frames` frames with tracking frames.
fn capture(dir: &Path, frames: u64) {
    let mut scene = Scene::load("head").expect("built-in scene");
    scene.camera.width = 16;
    scene.camera.height = 16;
    let stage = relume::stage::load_stage(STAGE).unwrap();
    let set = SetSpec::load(SET).unwrap().build(&stage);
    let spec = CaptureSpec {
        frames,
        fps: 240.0,
        tracking_period: Some(PERIOD),
        write_exr: false,
        write_fast: true,
        ..Default::default()
    };
    write_capture(&scene, &stage, &set, &spec, dir).expect("capture");
}

fn run_file(dir: &Path, name: &str, source_extra: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(
        &p,
        format!(
            "[source]\nrecording = \"rec\"\nstrip_labels = true\n{source_extra}\n\
             [basis]\nstage = \"{STAGE}\"\nconditions = \"{SET}\"\n\
             [demux]\nmode = \"sliding\"\npolicy = \"skip\"\nphase = \"tracking\"\n\
             [env]\nspin_deg_per_s = 45.0\n[fit]\ntemporal = \"smoother\"\nwork_width = 16\n\
             [output]\nsink = \"exr:unused\"\nworkers = 2\n"
        ),
    )
    .unwrap();
    p
}

fn sink(dir: &Path) -> Overrides {
    Overrides {
        sink: Some(format!("exr:{}", dir.display()).parse().unwrap()),
        ..Default::default()
    }
}

/// An EXR's header attributes (name → type and value bytes) and everything after the header
/// (offset table and pixel chunks). The `exr` crate writes custom attributes in a per-process
/// random order (a std HashMap), so the order is not compared (as in tools/same_output.py).
fn exr_split(b: &[u8]) -> (BTreeMap<Vec<u8>, Vec<u8>>, Vec<u8>) {
    assert_eq!(&b[..4], b"\x76\x2f\x31\x01", "not an EXR");
    let (mut i, mut attrs) = (8, BTreeMap::new());
    while b[i] != 0 {
        let n = i + b[i..].iter().position(|&c| c == 0).unwrap();
        let t = n + 1 + b[n + 1..].iter().position(|&c| c == 0).unwrap();
        let size = u32::from_le_bytes(b[t + 1..t + 5].try_into().unwrap()) as usize;
        attrs.insert(b[i..n].to_vec(), b[n + 1..t + 5 + size].to_vec());
        i = t + 5 + size;
    }
    (attrs, b[i + 1..].to_vec())
}

/// Every file of `a` and `b`, compared as [`exr_split`] does; the number of files.
fn assert_same_frames(a: &Path, b: &Path, what: &str) -> usize {
    let names = |d: &Path| {
        let mut v: Vec<_> = std::fs::read_dir(d)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        v.sort();
        v
    };
    let (na, nb) = (names(a), names(b));
    assert_eq!(na, nb, "{what}: the same file names");
    for n in &na {
        let fa = exr_split(&std::fs::read(a.join(n)).unwrap());
        let fb = exr_split(&std::fs::read(b.join(n)).unwrap());
        assert!(fa == fb, "{what}: {n:?} differs from the single run's");
    }
    na.len()
}

fn records(plan: &Path, k: usize) -> Vec<ChunkRecord> {
    (0..k)
        .map(|i| {
            serde_json::from_slice(&std::fs::read(chunk::record_path(plan, i)).unwrap()).unwrap()
        })
        .collect()
}

/// Plans `run` in K chunks, runs them (last first: order must not matter), verifies, and checks
/// the frames and the summed accounting against the single run.
fn chunked_equals_single(
    d: &Path,
    run: &Path,
    k: usize,
    warmup: Option<u64>,
    single: &Path,
    s: &RunSummary,
) -> chunk::PlanFile {
    let out = d.join(format!("out-k{k}"));
    let plan_dir = d.join(format!("plan-k{k}"));
    let ov = sink(&out);
    let opts = PlanOptions { chunks: k, warmup };
    let plan = chunk::make_plan(run, &ov, &opts, &plan_dir).unwrap();
    assert_eq!(plan.chunks.len(), k);
    for i in (0..k).rev() {
        chunk::run_chunk(run, &plan_dir, i, &ov, StopFlag::new()).unwrap();
    }
    let v = chunk::verify_plan(&plan_dir).unwrap();
    assert!(v.ok(), "K = {k}: {}", v.report(&plan_dir));
    let n = assert_same_frames(single, &out, &format!("K = {k}"));
    assert_eq!(n as u64, s.output_frames);
    // Summed accounting = the single run's (the demuxer is deterministic, so these are equalities).
    let r = records(&plan_dir, k);
    assert!(r.iter().all(|r| r.status == ChunkStatus::Complete));
    let sum = |f: &dyn Fn(&ChunkRecord) -> u64| r.iter().map(f).sum::<u64>();
    assert_eq!(sum(&|r| r.steps.time_steps), s.time_steps, "K = {k}: steps");
    assert_eq!(
        sum(&|r| r.steps.written + r.steps.resumed),
        s.output_frames,
        "K = {k}: written"
    );
    assert_eq!(
        sum(&|r| r.steps.skipped),
        s.skipped_steps,
        "K = {k}: skipped"
    );
    assert_eq!(
        sum(&|r| r.frames.owned[1] - r.frames.owned[0]),
        plan.recording_frames
    );
    let t = &plan.totals;
    assert_eq!(
        (
            t.input_frames,
            t.used_frames,
            t.dropped_frames,
            t.rejected_frames
        ),
        (
            s.input_frames,
            s.used_frames,
            s.dropped_frames,
            s.rejected_frames
        ),
        "K = {k}: the plan's frame accounting is the single run's"
    );
    for r in &r {
        let f = &r.frames;
        assert_eq!(
            f.read,
            f.used + f.dropped + f.rejected,
            "chunk {}: frames balance",
            r.chunk
        );
    }
    plan
}

fn single_run(run: &Path, out: &Path) -> RunSummary {
    let rf = RunFile::load(run).unwrap();
    let o = build_and_run(rf, run, &sink(out), StopFlag::new()).unwrap();
    o.summary.check_accounting().unwrap();
    o.summary
}

#[test]
fn chunked_runs_k_1_2_4_7_equal_one_run_and_the_plan_is_deterministic() {
    let d = tempfile::tempdir().unwrap();
    let d = d.path();
    capture(&d.join("rec"), 22 * u64::from(PERIOD));
    let run = run_file(d, "run.toml", "");
    let single = d.join("single");
    let s = single_run(&run, &single);
    assert!(s.output_frames > 200 && s.skipped_steps == 0, "{s}");
    for k in [1, 2, 4, 7] {
        chunked_equals_single(d, &run, k, None, &single, &s);
    }
    // Deterministic: the same input gives the same plan bytes.
    let again = d.join("plan-again");
    chunk::make_plan(
        &run,
        &sink(&d.join("out-k4")),
        &PlanOptions {
            chunks: 4,
            warmup: None,
        },
        &again,
    )
    .unwrap();
    for f in ["plan.json", "track.bin"] {
        assert!(
            std::fs::read(again.join(f)).unwrap()
                == std::fs::read(d.join("plan-k4").join(f)).unwrap(),
            "{f} differs between two plans of the same input"
        );
    }
    // A rerun writes only what is missing; an unchanged chunk writes nothing.
    let plan_dir = d.join("plan-k4");
    let (plan, _) = chunk::load_plan(&plan_dir).unwrap();
    let c = &plan.chunks[2];
    for g in [c.steps[0], c.steps[0] + 5] {
        let f = plan.sink_dir.join(format!("{}.{g:06}.exr", plan.sink_name));
        std::fs::remove_file(f).unwrap();
    }
    assert!(
        !chunk::verify_plan(&plan_dir).unwrap().ok(),
        "missing files are found"
    );
    let ov = sink(&d.join("out-k4"));
    let r = chunk::run_chunk(&run, &plan_dir, 2, &ov, StopFlag::new()).unwrap();
    assert_eq!(
        (r.steps.written, r.steps.resumed),
        (2, r.steps.time_steps - 2)
    );
    let r = chunk::run_chunk(&run, &plan_dir, 2, &ov, StopFlag::new()).unwrap();
    assert_eq!((r.steps.written, r.steps.resumed), (0, r.steps.time_steps));
    assert!(chunk::verify_plan(&plan_dir).unwrap().ok());
    assert_same_frames(&single, &d.join("out-k4"), "after reruns");
}

#[test]
fn chunks_of_an_unlabelled_stream_with_a_lost_frame_equal_one_run() {
    // A dropped and a duplicated frame: the phase lock is lost and re-acquired and frames are
    // rejected around them. The plans start from 1 frame of warm-up, too little where a chunk
    // starts inside a re-lock, so the planner must find those chunks' warm-up by dry-running them.
    let d = tempfile::tempdir().unwrap();
    let d = d.path();
    capture(&d.join("rec"), 22 * u64::from(PERIOD));
    let run = run_file(
        d,
        "faults.toml",
        "[source.faults]\ndrop = [120]\nduplicate = [40]\n",
    );
    let single = d.join("single");
    let s = single_run(&run, &single);
    assert!(
        s.skipped_steps > 0 || s.rejected_frames > 0,
        "the fault shows: {s}"
    );
    let mut grown = 0;
    for k in [2, 7] {
        let plan = chunked_equals_single(d, &run, k, Some(1), &single, &s);
        grown += plan.chunks.iter().filter(|c| c.warmup > 1).count();
    }
    assert!(
        grown > 0,
        "some chunk needed more than 1 frame of warm-up (the planner grew it)"
    );
}
