//! `relume plan --verify PLAN/`: every step of the sequence present exactly once, the chunks'
//! accounting summed and checked against the whole sequence's, and the command that reruns every
//! chunk that is missing, failed or incomplete.

use super::{load_plan, record_path, ChunkRecord, ChunkStatus, PlanFile};
use anyhow::Result;
use std::collections::BTreeSet;
use std::fmt::Write as _;
use std::path::Path;

/// What `--verify` found.
#[derive(Clone, Debug)]
pub struct Verification {
    pub plan: PlanFile,
    /// Chunks without a `chunk-i.json` (never ran, or killed before writing it).
    pub missing: Vec<usize>,
    /// Chunks whose record says failed or stopped, or is stale (another plan) or unreadable.
    pub failed: Vec<(usize, String)>,
    /// Emitted steps without a file.
    pub missing_steps: Vec<u64>,
    /// Files in the sequence that no step of the plan writes (a skipped step, a step past the end).
    pub unexpected_files: Vec<u64>,
    /// Accounting equations that do not hold, with their numbers.
    pub broken: Vec<String>,
    /// The chunks' summed accounting, as printed.
    pub summary: String,
}

impl Verification {
    /// Whether everything holds.
    #[must_use]
    pub fn ok(&self) -> bool {
        self.missing.is_empty()
            && self.failed.is_empty()
            && self.missing_steps.is_empty()
            && self.unexpected_files.is_empty()
            && self.broken.is_empty()
    }

    /// Chunks to run again (missing, failed, or owning a missing step).
    #[must_use]
    pub fn rerun(&self) -> Vec<usize> {
        let mut r: BTreeSet<usize> = self.missing.iter().copied().collect();
        r.extend(self.failed.iter().map(|f| f.0));
        for &g in &self.missing_steps {
            if let Some(c) = self
                .plan
                .chunks
                .iter()
                .find(|c| (c.steps[0]..c.steps[1]).contains(&g))
            {
                r.insert(c.index);
            }
        }
        r.into_iter().collect()
    }

    /// The report, with the rerun commands when something is missing.
    #[must_use]
    pub fn report(&self, plan_dir: &Path) -> String {
        let mut o = self.summary.clone();
        for i in &self.missing {
            let _ = writeln!(o, "chunk {i}: missing (no chunk-{i}.json)");
        }
        for (i, why) in &self.failed {
            let _ = writeln!(o, "chunk {i}: {why}");
        }
        if !self.missing_steps.is_empty() {
            let _ = writeln!(
                o,
                "{} steps have no file (first: {:?})",
                self.missing_steps.len(),
                &self.missing_steps[..self.missing_steps.len().min(8)]
            );
        }
        if !self.unexpected_files.is_empty() {
            let _ = writeln!(
                o,
                "{} files belong to no step of the plan (first: {:?})",
                self.unexpected_files.len(),
                &self.unexpected_files[..self.unexpected_files.len().min(8)]
            );
        }
        for b in &self.broken {
            let _ = writeln!(o, "accounting: {b}");
        }
        let rerun = self.rerun();
        if !rerun.is_empty() {
            let list: Vec<String> = rerun.iter().map(ToString::to_string).collect();
            let _ = writeln!(o, "rerun:");
            for i in &rerun {
                let _ = writeln!(
                    o,
                    "  relume process {} --plan {} --chunk {i}",
                    self.plan.run.display(),
                    plan_dir.display()
                );
            }
            let _ = writeln!(
                o,
                "  or: sbatch --array={} tools/slurm/relight.sbatch {} {}",
                list.join(","),
                self.plan.run.display(),
                plan_dir.display()
            );
        }
        let _ = writeln!(
            o,
            "{}",
            if self.ok() {
                "plan verified: OK"
            } else {
                "plan verified: FAILED"
            }
        );
        o
    }
}

/// The step numbers of the sequence's files on disk.
fn files_on_disk(plan: &PlanFile) -> BTreeSet<u64> {
    let prefix = format!("{}.", plan.sink_name);
    std::fs::read_dir(&plan.sink_dir)
        .map(|rd| {
            rd.filter_map(|e| e.ok())
                .filter_map(|e| {
                    let n = e.file_name().into_string().ok()?;
                    let d = n.strip_prefix(&prefix)?.strip_suffix(".exr")?;
                    (d.len() >= 6 && d.bytes().all(|b| b.is_ascii_digit()))
                        .then(|| d.parse().ok())
                        .flatten()
                })
                .collect()
        })
        .unwrap_or_default()
}

/// Checks the plan in `plan_dir` against its chunks' records and the files on disk.
///
/// # Errors
/// The plan itself cannot be read (every other problem is in the [`Verification`]).
pub fn verify_plan(plan_dir: &Path) -> Result<Verification> {
    let (plan, plan_digest) = load_plan(plan_dir)?;
    let mut v = Verification {
        plan: plan.clone(),
        missing: Vec::new(),
        failed: Vec::new(),
        missing_steps: Vec::new(),
        unexpected_files: Vec::new(),
        broken: Vec::new(),
        summary: String::new(),
    };
    let mut records: Vec<ChunkRecord> = Vec::new();
    for c in &plan.chunks {
        let p = record_path(plan_dir, c.index);
        let Ok(b) = std::fs::read(&p) else {
            v.missing.push(c.index);
            continue;
        };
        match serde_json::from_slice::<ChunkRecord>(&b) {
            Err(e) => v
                .failed
                .push((c.index, format!("{}: unreadable: {e}", p.display()))),
            Ok(r) if r.plan_digest != plan_digest => v
                .failed
                .push((c.index, "record of another plan (stale)".into())),
            Ok(r) if r.status != ChunkStatus::Complete => v.failed.push((
                c.index,
                format!("{:?}: {}", r.status, r.error.clone().unwrap_or_default()),
            )),
            Ok(r) => records.push(r),
        }
    }
    // Every step exactly once: the ranges tile 0..S, and every emitted step has one file.
    let t = &plan.totals;
    let mut next = 0;
    for c in &plan.chunks {
        if c.steps[0] != next {
            v.broken.push(format!(
                "chunk {} starts at step {}, expected {next}",
                c.index, c.steps[0]
            ));
        }
        next = c.steps[1];
    }
    if next != t.time_steps {
        v.broken.push(format!(
            "the chunks end at step {next}, the sequence has {}",
            t.time_steps
        ));
    }
    let skipped: BTreeSet<u64> = plan.skipped_steps.iter().copied().collect();
    let files = files_on_disk(&plan);
    v.missing_steps = (0..t.time_steps)
        .filter(|g| !skipped.contains(g) && !files.contains(g))
        .collect();
    v.unexpected_files = files
        .iter()
        .copied()
        .filter(|g| *g >= t.time_steps || skipped.contains(g))
        .collect();
    check_sums(&plan, &records, &mut v);
    Ok(v)
}

/// The summed accounting of the complete chunks against the whole sequence's.
fn check_sums(plan: &PlanFile, records: &[ChunkRecord], v: &mut Verification) {
    let t = &plan.totals;
    let sum = |f: &dyn Fn(&ChunkRecord) -> u64| records.iter().map(f).sum::<u64>();
    let steps = sum(&|r| r.steps.time_steps);
    let out = sum(&|r| r.steps.written + r.steps.resumed);
    let skipped = sum(&|r| r.steps.skipped);
    let owned = sum(&|r| r.frames.owned[1] - r.frames.owned[0]);
    let read = sum(&|r| r.frames.read);
    let complete = records.len() == plan.chunks.len();
    v.summary = format!(
        "sequence: {} frames = used {} + dropped {} + rejected {}; {} steps = {} written + {} skipped\nchunks ({} of {} complete): {} steps = {} written or resumed + {} skipped; {} frames owned ({} read, warm-up and tail included)\n",
        t.input_frames, t.used_frames, t.dropped_frames, t.rejected_frames, t.time_steps,
        t.emitted_steps, t.skipped_steps, records.len(), plan.chunks.len(), steps, out, skipped,
        owned, read
    );
    if t.input_frames != t.used_frames + t.dropped_frames + t.rejected_frames {
        v.broken.push("the sequence's frames do not balance".into());
    }
    for r in records {
        let s = &r.steps;
        if s.written + s.resumed + s.skipped != s.time_steps {
            v.broken.push(format!(
                "chunk {}: {} + {} + {} != {} steps",
                r.chunk, s.written, s.resumed, s.skipped, s.time_steps
            ));
        }
        let f = &r.frames;
        if f.read != f.used + f.dropped + f.rejected {
            v.broken.push(format!(
                "chunk {}: frames {} != {} + {} + {}",
                r.chunk, f.read, f.used, f.dropped, f.rejected
            ));
        }
    }
    if complete {
        for (name, got, want) in [
            ("steps", steps, t.time_steps),
            ("written", out, t.emitted_steps),
            ("skipped", skipped, t.skipped_steps),
            ("owned frames", owned, plan.recording_frames),
        ] {
            if got != want {
                v.broken
                    .push(format!("summed {name} {got} != the sequence's {want}"));
            }
        }
    }
}
