//! The `relume` binary's commands, run as a user runs them (`env!("CARGO_BIN_EXE_relume")`), and
//! the crate graph the application is built from.

/// Generated bad inputs to every subcommand: exit 0 or 2 with a message, never a crash.
mod bad_input_harness;
/// `docs/configuration.md` lists exactly the run-file keys the parser takes.
mod configuration_reference;
/// Each workspace crate depends only on the crates below it.
mod crate_layering;
/// Faults mid-run (SIGINT, disk full, folder gone, frame truncated), then an identical resume.
mod faults_then_resume;
/// The CLI robustness harness's fixture, case generator and runner.
mod harness_util;
/// Inputs that once crashed the binary now exit 2 naming the input and what is allowed.
mod input_limits;
/// The phase lock finds the schedule on every shipped condition set, through the binary.
mod live_lock;
/// A photograph directory's `index.json` and `relume relight`'s flags are checked first.
mod photo_index_checks;
/// `relume relight`'s shared helpers: run the binary, simulate a small photograph directory.
mod photos_util;
/// Long offline commands draw a progress bar on a terminal only.
mod progress_bars;
/// Every command of the README runs as written.
mod readme_commands;
/// `relume relight` of simulated photographs, with edits from flags and from a file.
mod relight_command;
/// `relume report --quick`: every section, table and plot, with consistent numbers.
mod report;
/// Every run file in `configs/runs/` writes frames after its README's capture commands.
mod run_files_from_the_readme;
/// `relume stage-program` writes the runtime's schedule; `relume capture --program` records it.
mod stage_program;
