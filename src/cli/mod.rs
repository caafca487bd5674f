//! The command line: the subcommands parsed by clap into plain data ([`Cli`]), then one job per
//! subcommand, each in its own module. The binary (`src/main.rs`) only sets up logging and maps
//! errors to exit statuses ([`exit_status`]).

pub mod capture;
pub mod demo;
pub mod eval;
pub mod fit;
pub mod plan;
pub mod probe;
pub mod process;
pub mod relight;
pub mod report;
pub mod simulate;
pub mod stage_program;

use crate::envmap::io;
use crate::factor::Space;
use anyhow::{bail, Result};
use clap::{Parser, Subcommand};
use fit::{check_work_width, FitArgs, MAX_LOCAL_LIGHTS};
use plan::PlanArgs;
use process::ProcessArgs;
use std::path::PathBuf;

/// A closed choice of the core's that a flag takes by its kebab-case name (the name its serde
/// form uses too), listed in `--help`.
pub trait Choice: Copy + Send + Sync + 'static {
    /// Every value, in the order `--help` lists them.
    const ALL: &'static [Self];
    /// The value's name on the command line.
    fn name(self) -> &'static str;
}

/// The value parser of a [`Choice`] flag.
#[must_use]
pub fn choice<T: Choice>() -> impl clap::builder::TypedValueParser<Value = T> {
    use clap::builder::TypedValueParser as _;
    clap::builder::PossibleValuesParser::new(T::ALL.iter().map(|v| v.name())).map(|s| {
        *T::ALL
            .iter()
            .find(|v| v.name() == s)
            .expect("clap accepted a listed name")
    })
}

impl Choice for crate::fit::Solver {
    const ALL: &'static [Self] = &[Self::Exact, Self::NelderMead, Self::NelderMeadEm];
    fn name(self) -> &'static str {
        crate::fit::Solver::name(self)
    }
}

impl Choice for Space {
    const ALL: &'static [Self] = &Space::ALL;
    fn name(self) -> &'static str {
        Space::name(self)
    }
}

impl Choice for crate::fit_joint::FitKind {
    const ALL: &'static [Self] = &[Self::Joint, Self::Paper, Self::Projected];
    fn name(self) -> &'static str {
        crate::fit_joint::FitKind::name(self)
    }
}

impl Choice for io::NonFinitePolicy {
    const ALL: &'static [Self] = &[Self::Reject, Self::Zero];
    fn name(self) -> &'static str {
        match self {
            Self::Reject => "reject",
            Self::Zero => "zero",
        }
    }
}

/// The value parser of every float flag: a finite number, so that `nan` or `inf` is a usage
/// error naming the flag instead of a panic or a silent NaN deep inside a job.
///
/// # Errors
/// Not a number, or not finite.
pub fn finite_f64(s: &str) -> Result<f64, String> {
    let v: f64 = s
        .trim()
        .parse()
        .map_err(|e| format!("{s:?} is not a number ({e})"))?;
    if v.is_finite() {
        Ok(v)
    } else {
        Err(format!("{s:?}: must be a finite number"))
    }
}

/// [`finite_f64`] for `f32` flags (also rejects values beyond `f32`'s range).
///
/// # Errors
/// Not a number, or not finite as an `f32`.
pub fn finite_f32(s: &str) -> Result<f32, String> {
    let v = finite_f64(s)? as f32;
    if v.is_finite() {
        Ok(v)
    } else {
        Err(format!("{s:?}: beyond the range of a 32-bit float"))
    }
}

#[derive(Parser)]
#[command(
    name = "relume",
    version = concat!(env!("CARGO_PKG_VERSION"), " (commit ", env!("RELUME_COMMIT"), ")"),
    about = "Relight light-stage captures with SH + local lights"
)]
pub struct Cli {
    #[command(subcommand)]
    pub cmd: Cmd,
}

/// The stage of a command that names none.
pub const DEFAULT_STAGE: &str = "ls253";
/// The condition set of a command that names none.
pub const DEFAULT_CONDITIONS: &str = "9+11";

/// What is photographed, and on which stage under which conditions (simulate, capture). The
/// stage and the conditions are options so that `capture --program` can tell a given flag from
/// the default.
#[derive(clap::Args, Clone)]
pub struct SubjectArgs {
    /// Scene file or built-in name (head, helmet, plant, sphere).
    #[arg(long, default_value = "head")]
    pub scene: String,
    /// Stage file or built-in name (ls156, ls253, ...) [default: ls253].
    #[arg(long)]
    pub stage: Option<String>,
    /// Condition-set file or built-in name (9+11, 4+6, 4+16, 16+4, olat, sh2, sh4) [default: 9+11].
    #[arg(long)]
    pub conditions: Option<String>,
}

#[derive(Subcommand)]
pub enum Cmd {
    /// Factorise an EM into SH + local lights and fit the combination weights.
    Fit {
        /// The EM (OpenEXR or Radiance .hdr, lat-long 2:1).
        #[arg(long)]
        env: PathBuf,
        /// NaN/Inf pixels.
        #[arg(long, value_parser = choice::<io::NonFinitePolicy>(), default_value = "reject")]
        non_finite: io::NonFinitePolicy,
        #[command(flatten)]
        fit: FitArgs,
    },
    /// Relight a capture (a recording or a camera) against an EM over time and stream it to a
    /// sink (the main job).
    Process(ProcessArgs),
    /// Split a recorded run into K chunks for a cluster (`--chunks K --out PLAN/`), or check
    /// the chunks' merged output (`--verify PLAN/`). See README "Running on a cluster (Slurm)".
    Plan(PlanArgs),
    /// Check a capture before a long run: frames, size, pixel format, rate, timestamp gaps,
    /// saturation, the brightness trace and where the phase lock puts each condition.
    Probe(probe::ProbeArgs),
    /// Simulate a subject on a light stage: OLAT stack, condition photographs, ground truth.
    Simulate {
        #[command(flatten)]
        subject: SubjectArgs,
        #[arg(long)]
        out: PathBuf,
        /// Scene time, seconds.
        #[arg(value_parser = crate::cli::finite_f64, long, default_value_t = 0.0)]
        time: f64,
        /// Also write every OLAT image.
        #[arg(long)]
        olat: bool,
        /// Also write the ground truth under this EM.
        #[arg(long)]
        env: Option<PathBuf>,
    },
    /// Record a simulated time-multiplexed capture (frame k lit by condition k mod N).
    Capture {
        #[command(flatten)]
        subject: SubjectArgs,
        #[arg(long)]
        out: PathBuf,
        /// Camera frames.
        #[arg(long, default_value_t = 120)]
        frames: u64,
        /// Camera frame rate [default: 240].
        #[arg(value_parser = crate::cli::finite_f64, long)]
        fps: Option<f64>,
        /// A tracking (all-on) frame every T frames (T-1 a multiple of N).
        #[arg(long)]
        tracking_period: Option<u32>,
        /// Take the stage, conditions, tracking period, rate and sequence from this stage
        /// program (`relume stage-program`); a flag that disagrees with it is an error.
        #[arg(long)]
        program: Option<PathBuf>,
        /// Frames whose LEDs do not fire (comma-separated indices).
        #[arg(long, value_delimiter = ',')]
        drop: Vec<u64>,
        /// Skip the per-frame EXRs (fast form only).
        #[arg(long)]
        no_exr: bool,
        /// Hold the subject at this scene time in every frame (a motion-free reference).
        #[arg(value_parser = crate::cli::finite_f64, long)]
        freeze_at: Option<f64>,
        /// Replace the scene's motion by a constant head turn about +Y, degrees per second.
        #[arg(value_parser = crate::cli::finite_f64, long, allow_hyphen_values = true)]
        yaw_speed: Option<f64>,
        /// Image size WIDTHxHEIGHT instead of the scene's camera (e.g. 128x128 for a quick look).
        #[arg(long)]
        size: Option<String>,
        /// Write ground-truth relit frames at these scene times (comma-separated seconds) to OUT/truth/.
        #[arg(value_parser = crate::cli::finite_f64, long, value_delimiter = ',')]
        truth_at: Vec<f64>,
        /// The EM of the ground-truth frames.
        #[arg(long)]
        truth_env: Option<PathBuf>,
    },
    /// Write what a light-stage sequencer needs (program.json, drive.csv, sequence.csv): every
    /// condition's LED drive levels and one period of the schedule.
    StageProgram(stage_program::StageProgramArgs),
    /// Write the accuracy/time report (Markdown + SVG plots): every knob that trades one for the other.
    Report {
        /// Output directory.
        #[arg(long, default_value = "report_out")]
        out: PathBuf,
        /// Seconds instead of minutes: fewer EMs, tiny resolutions, 1-3 repeats.
        #[arg(long)]
        quick: bool,
        /// Only these sections (comma-separated: budget, solver, resolution, lights, precision,
        /// temporal, throughput, cluster, motion).
        #[arg(long = "section", value_delimiter = ',')]
        only: Vec<String>,
    },
    /// Relight basis photographs (a `relume simulate` directory) against an EM, with edits.
    Relight {
        /// Directory with index.json and one EXR per basis photograph.
        #[arg(long)]
        photos: PathBuf,
        /// The EM.
        #[arg(long)]
        env: PathBuf,
        /// A lighting edit (repeatable), e.g. light=L3:scale=0.5, light=L1:widen=0.4, sh:scale=1.2
        #[arg(long = "edit")]
        edits: Vec<String>,
        /// A saved edit file ([[edits]] tables).
        #[arg(long)]
        edit_file: Option<PathBuf>,
        #[arg(long, value_parser = choice::<Space>(), default_value = crate::method::DEFAULT_OBJECTIVE.name())]
        objective: Space,
        #[arg(value_parser = crate::cli::finite_f64, long, default_value_t = crate::method::DEFAULT_W_MAX)]
        w_max: f64,
        #[arg(long, default_value_t = crate::method::DEFAULT_WORK_WIDTH)]
        work_width: usize,
        /// Output EXR (linear).
        #[arg(long)]
        out: PathBuf,
        /// Also a tone-mapped PNG.
        #[arg(long)]
        png: Option<PathBuf>,
        /// PNG exposure in stops.
        #[arg(value_parser = crate::cli::finite_f32, long, default_value_t = 0.0)]
        exposure: f32,
    },
    /// Relight a simulated subject with SH-only, local-only and the fitted combination at one
    /// budget, compare each with the ground truth, and write the four images side by side.
    Eval {
        #[arg(long, default_value = "head")]
        scene: String,
        #[arg(long, default_value = "ls253")]
        stage: String,
        #[arg(long)]
        env: PathBuf,
        /// Budget N.
        #[arg(long, default_value_t = 20)]
        budget: usize,
        /// SH order of the combination (default: largest with (L+1)^2 <= N/2).
        #[arg(long)]
        sh_order: Option<usize>,
        #[arg(value_parser = crate::cli::finite_f64, long, default_value_t = crate::method::DEFAULT_WIDTH_DEG)]
        width_deg: f64,
        #[arg(long, value_parser = choice::<Space>(), default_value = crate::method::DEFAULT_OBJECTIVE.name())]
        objective: Space,
        #[arg(long, default_value_t = crate::method::DEFAULT_WORK_WIDTH)]
        work_width: usize,
        /// The fit of the combination: joint (default), paper (the paper's 12-weight fit), projected.
        #[arg(long, value_parser = choice::<crate::fit_joint::FitKind>(), default_value = "joint")]
        fit: crate::fit_joint::FitKind,
        /// Photograph through the stated camera sensor (12-bit, full well 10000 e-, read noise
        /// 10 e-, all-on frame at 80% of full well, fixed seed).
        #[arg(long)]
        noise: bool,
        /// Where to write the side-by-side PNG.
        #[arg(long)]
        png: Option<PathBuf>,
        #[arg(long)]
        json: bool,
    },
    /// The main job on built-in defaults (no files needed): fit the built-in EM and print the
    /// table; relight the default simulated subject against it (comparison PNG); record a short
    /// simulated performance and stream it through the relighting pipeline.
    Demo {
        /// Output directory.
        #[arg(long, default_value = "demo_out")]
        out: PathBuf,
        /// Camera frames of the recorded performance.
        #[arg(long, default_value_t = 63)]
        frames: u64,
        #[command(flatten)]
        fit: FitArgs,
    },
}

/// Exit status when the output could not be written (a sink or disk fault during a run).
pub const EXIT_FAULT: u8 = 1;
/// Exit status for every error in the command line or in an input (file, run file, scene,
/// photographs, EM, recording); clap uses the same status for usage errors.
pub const EXIT_INPUT: u8 = 2;

/// The exit status of a failed command: [`EXIT_FAULT`] when writing the output failed,
/// [`EXIT_INPUT`] for everything else, `128 + signal` for an offline run a signal stopped.
pub fn exit_status(e: &anyhow::Error) -> u8 {
    use relume_pipeline::run::RunError;
    if let Some(i) = e.downcast_ref::<process::Interrupted>() {
        return u8::try_from(128 + i.signal).unwrap_or(EXIT_FAULT);
    }
    let output_fault = e.chain().any(|c| {
        matches!(c.downcast_ref::<RunError>(), Some(RunError::Sink { .. }))
            || c.downcast_ref::<std::io::Error>().is_some_and(|io| {
                matches!(
                    io.kind(),
                    std::io::ErrorKind::StorageFull | std::io::ErrorKind::WriteZero
                )
            })
    });
    if output_fault {
        EXIT_FAULT
    } else {
        EXIT_INPUT
    }
}

/// The error and its causes on one line, each cause once: many errors already print their
/// source in their own message, so a cause whose text is already there is not repeated.
pub fn error_text(e: &anyhow::Error) -> String {
    let mut out = String::new();
    for c in e.chain() {
        let t = c.to_string();
        if !out.contains(&t) {
            if !out.is_empty() {
                out.push_str(": ");
            }
            out.push_str(&t);
        }
    }
    out
}

/// Runs one subcommand.
// long-fn: one arm per subcommand, each only moving the parsed flags into its job's settings.
pub fn run(cmd: Cmd) -> Result<()> {
    match cmd {
        Cmd::Fit {
            env,
            non_finite,
            fit,
        } => fit::cmd_fit(&env, non_finite, &fit),
        Cmd::Process(p) => process::cmd_process(&p),
        Cmd::Plan(a) => plan::cmd_plan(a),
        Cmd::Probe(a) => probe::cmd_probe(&a),
        Cmd::Simulate {
            subject:
                SubjectArgs {
                    scene,
                    stage,
                    conditions,
                },
            out,
            time,
            olat,
            env,
        } => {
            if !time.is_finite() {
                bail!("--time {time}: must be a finite scene time, seconds");
            }
            simulate::run_simulate(&simulate::SimulateArgs {
                scene,
                stage: stage.unwrap_or_else(|| DEFAULT_STAGE.into()),
                conditions: conditions.unwrap_or_else(|| DEFAULT_CONDITIONS.into()),
                out,
                time,
                write_olat: olat,
                env,
            })
        }
        Cmd::Capture {
            subject:
                SubjectArgs {
                    scene,
                    stage,
                    conditions,
                },
            out,
            frames,
            fps,
            tracking_period,
            program,
            drop,
            no_exr,
            freeze_at,
            yaw_speed,
            size,
            truth_at,
            truth_env,
        } => capture::run_capture(&capture::CaptureArgs {
            scene,
            stage,
            conditions,
            fps,
            program,
            out,
            spec: crate::sim::capture::CaptureSpec {
                frames,
                tracking_period,
                drop,
                write_exr: !no_exr,
                freeze_at,
                ..Default::default()
            },
            yaw_speed,
            size,
            truth_at,
            truth_env,
        }),
        Cmd::StageProgram(a) => stage_program::cmd_stage_program(&a),
        Cmd::Report { out, quick, only } => report::cmd_report(out, quick, only),
        Cmd::Relight {
            photos,
            env,
            edits,
            edit_file,
            objective,
            w_max,
            work_width,
            out,
            png,
            exposure,
        } => relight::cmd_relight(
            crate::photos::RelightArgs {
                photos,
                env: io::load(&env, &Default::default())?.0,
                objective,
                w_max,
                work_width,
                edits: relight::edit_set(&edits, edit_file.as_deref())?,
            },
            &out,
            png.as_deref(),
            exposure,
        ),
        Cmd::Eval {
            scene,
            stage,
            env,
            budget,
            sh_order,
            width_deg,
            objective,
            work_width,
            fit,
            noise,
            png,
            json,
        } => {
            check_work_width(work_width)?;
            if budget == 0 || budget > MAX_LOCAL_LIGHTS {
                bail!("--budget {budget}: allowed range is 1..={MAX_LOCAL_LIGHTS}");
            }
            if let Some(o) = sh_order.filter(|&o| o > 8) {
                bail!("--sh-order {o}: allowed range is 0..=8");
            }
            if !(width_deg > 0.0 && width_deg <= 180.0) {
                bail!("--width-deg {width_deg}: allowed range is (0, 180]");
            }
            eval::run_eval(&eval::EvalArgs {
                scene,
                stage,
                env,
                settings: crate::sim::eval::EvalSettings {
                    budget,
                    sh_order,
                    width_deg,
                    work_width,
                    objective,
                    fit,
                    noise: noise.then(crate::sim::render::SensorNoise::default),
                    ..Default::default()
                },
                json,
                png,
            })
        }
        Cmd::Demo { out, frames, fit } => demo::demo(&out, frames, &fit),
    }
}

#[cfg(test)]
mod tests {
    use super::Choice;

    /// Each name a flag takes is the value's serde name, so a run file, a JSON report and the
    /// command line spell a choice the same way.
    fn names_are_serde_names<T>()
    where
        T: Choice + serde::de::DeserializeOwned + PartialEq + std::fmt::Debug,
    {
        for &v in T::ALL {
            let back: T = serde_json::from_str(&format!("\"{}\"", v.name())).unwrap();
            assert_eq!(back, v, "{}", v.name());
        }
    }

    #[test]
    fn every_choice_flag_takes_the_serde_names() {
        names_are_serde_names::<crate::fit::Solver>();
        names_are_serde_names::<crate::factor::Space>();
        names_are_serde_names::<crate::fit_joint::FitKind>();
        names_are_serde_names::<crate::envmap::io::NonFinitePolicy>();
    }
}
