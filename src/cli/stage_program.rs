//! `relume stage-program`: writes what a light-stage sequencer needs to show a capture (the
//! core's [`crate::stage::program`] format: `program.json`, `drive.csv`, `sequence.csv`), and the
//! link between a program and relume's schedule that `relume capture --program` uses.
//!
//! The sequence is one period of [`schedule_label`], the function the recording format, the
//! demuxer and the simulator schedule by, so a program and a capture agree slot by slot.

use crate::sim::capture::{DEFAULT_CAPTURE_FPS, MAX_CAPTURE_FPS, MIN_CAPTURE_FPS};
use crate::sim::conditions::SetSpec;
use crate::stage::conditions::ConditionSet;
use crate::stage::program::StageProgram;
use crate::stage::{load_stage, Stage};
use anyhow::{bail, Result};
use relume_pipeline::recording::schedule_label;
use relume_pipeline::Label;
use std::path::{Path, PathBuf};

/// Flags of `relume stage-program`.
#[derive(clap::Args, Clone, Debug)]
pub struct StageProgramArgs {
    /// Stage file or built-in name (ls156, ls253, ...).
    #[arg(long, default_value = super::DEFAULT_STAGE)]
    pub stage: String,
    /// Condition-set file or built-in name (9+11, 4+6, 4+16, 16+4, olat, sh2, sh4).
    #[arg(long, default_value = super::DEFAULT_CONDITIONS)]
    pub conditions: String,
    /// A tracking (all-on) frame every T frames (T-1 a multiple of the conditions).
    #[arg(long)]
    pub tracking_period: Option<u32>,
    /// Camera frame rate.
    #[arg(value_parser = crate::cli::finite_f64, long, default_value_t = DEFAULT_CAPTURE_FPS)]
    pub fps: f64,
    /// Output directory (created; program files in it are replaced).
    #[arg(long)]
    pub out: PathBuf,
}

/// Writes the program of the flags' stage, conditions, tracking period and rate.
///
/// # Errors
/// Loading the stage or the conditions, a rate or tracking period out of range, writing.
pub fn cmd_stage_program(a: &StageProgramArgs) -> Result<()> {
    let stage = load_stage(&a.stage)?;
    let set = SetSpec::load(&a.conditions)?.build(&stage);
    let program = build_program(&stage, &set, a.fps, a.tracking_period)?;
    program.write(&a.out)?;
    println!(
        "{}: program.json, drive.csv, sequence.csv ({} LEDs of {}, {} conditions of {}, {} slots a period at {} fps)",
        a.out.display(),
        stage.len(),
        stage.name,
        set.conditions.len(),
        set.name,
        program.json.sequence.len(),
        a.fps
    );
    Ok(())
}

/// The program of `set` on `stage`: one period of relume's schedule at `fps`.
///
/// # Errors
/// `fps` outside the capture's range, a tracking period whose `T − 1` is not a positive
/// multiple of the conditions.
pub fn build_program(
    stage: &Stage,
    set: &ConditionSet,
    fps: f64,
    tracking_period: Option<u32>,
) -> Result<StageProgram> {
    if !(MIN_CAPTURE_FPS..=MAX_CAPTURE_FPS).contains(&fps) {
        bail!("--fps {fps:?}: allowed range is {MIN_CAPTURE_FPS}..={MAX_CAPTURE_FPS}");
    }
    let n = set.conditions.len();
    if let Some(t) =
        tracking_period.filter(|&t| t < 2 || !(t as usize - 1).is_multiple_of(n.max(1)))
    {
        bail!(
            "--tracking-period {t}: T − 1 must be a positive multiple of the {n} conditions of `{}` (e.g. {})",
            set.name,
            n + 1
        );
    }
    let period = tracking_period.map_or(n, |t| t as usize);
    let sequence: Vec<Option<usize>> = (0..period as u64)
        .map(|k| match schedule_label(k, n, tracking_period) {
            Label::Condition(c) => Some(c as usize),
            _ => None,
        })
        .collect();
    Ok(StageProgram::new(
        stage,
        set,
        fps,
        tracking_period,
        &sequence,
    )?)
}

/// The program's sequence as frame labels, slot 0 first, checked slot by slot against relume's
/// schedule (the recording format and the demuxer read no other); `dir` names the program.
///
/// # Errors
/// A slot showing something else than [`schedule_label`] gives there.
pub fn program_labels(p: &StageProgram, dir: &Path) -> Result<Vec<Label>> {
    let n = p.json.conditions.len();
    let tp = p.json.tracking_period;
    p.sequence()
        .iter()
        .enumerate()
        .map(|(s, c)| {
            let label = c.map_or(Label::Tracking, |c| Label::Condition(c as u32));
            let want = schedule_label(s as u64, n, tp);
            if label != want {
                bail!(
                    "{}: sequence slot {s} shows {label}, relume's schedule shows {want} there \
                     (slot 0 the tracking frame if there is one, then the conditions in order; \
                     the recording format and the demuxer read no other order)",
                    dir.join(crate::stage::program::PROGRAM_FILE).display()
                );
            }
            Ok(label)
        })
        .collect()
}
