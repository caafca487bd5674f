//! The CLI robustness harness. It runs the real `relume` binary against generated bad
//! inputs: every subcommand with mutated flags, and mutated run files, scenes, stages, condition
//! sets, light lists, `index.json`, edit files, manifests, truncated or garbage EXR/HDR files and
//! recordings with missing frames. Each run must exit 0 or 2 with a message: never a panic
//! (status 101), an abort or other signal, a hang (the per-case time limit) or an out-of-memory
//! (the address space is capped, so a runaway allocation aborts and fails the case).
//!
//! CI runs `CASES` cases from a fixed seed in bounded time; `tools/cli-harness.sh` runs it longer
//! (`RELUME_HARNESS_CASES`, `RELUME_HARNESS_SEED`). What it found is in `tests/HARD_CASES.md`.

use crate::harness_util::*;

/// Cases in CI (at least 2,000, the harness's goal).
const CASES: usize = 2000;

#[test]
fn the_binary_exits_0_or_2_with_a_message_on_every_generated_bad_input() {
    let cases: usize = std::env::var("RELUME_HARNESS_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(CASES);
    let seed: u64 = std::env::var("RELUME_HARNESS_SEED")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(0x5eed_1414);
    let dir = tempfile::tempdir().unwrap();
    let fx = Fixture::build(dir.path());
    let report = run_cases(&fx, seed, cases);
    println!("{}", report.table());
    assert!(report.total >= cases, "ran {} of {cases}", report.total);
    assert!(
        report.failures.is_empty(),
        "{} of {} cases failed (seed {seed}); the first ones:\n{}",
        report.failures.len(),
        report.total,
        report
            .failures
            .iter()
            .take(12)
            .map(|f| f.to_string())
            .collect::<Vec<_>>()
            .join("\n\n")
    );
}
