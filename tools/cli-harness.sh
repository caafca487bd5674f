#!/usr/bin/env bash
# The CLI robustness harness (tests/cli/bad_input_harness.rs) for longer than CI runs it:
#   tools/cli-harness.sh [CASES] [SEED]     (defaults: 20000 cases, a seed from the clock)
# Prints the seed first, so a failing run can be repeated exactly. Findings go in tests/HARD_CASES.md.
set -euo pipefail
cd "$(dirname "$0")/.."
cases="${1:-20000}"
seed="${2:-$(date +%s)}"
echo "cli-harness: $cases cases, seed $seed"
RELUME_HARNESS_CASES="$cases" RELUME_HARNESS_SEED="$seed" \
  cargo test --release --test cli bad_input_harness -- --nocapture
