#!/usr/bin/env bash
# Runs each `cargo fuzz` target of fuzz/ for a few seconds on its seeded corpus.
#
#   tools/fuzz-smoke.sh [SECONDS_PER_TARGET]     (default 10)
#
# Needs cargo-fuzz and a nightly toolchain; without them it says so and exits 0 (CI calls it only
# when both are there; `cargo test --test process fuzz_replay` replays the same entry points on stable).
# New inputs libFuzzer finds go to a temporary directory, not into the committed corpus; a crash
# leaves its reproducer in fuzz/artifacts/<target>/ and makes the script fail. Copy reproducers to
# tests/data/envmaps/fuzzed/<target>/ so the stable replay keeps them as regressions.
set -euo pipefail
secs=${1:-10}
cd "$(dirname "$0")/.."
if ! cargo fuzz --version >/dev/null 2>&1; then
  echo "fuzz-smoke: cargo-fuzz is not installed (cargo install cargo-fuzz); skipped"
  exit 0
fi
if ! rustup toolchain list 2>/dev/null | grep -q '^nightly'; then
  echo "fuzz-smoke: no nightly toolchain; skipped"
  exit 0
fi
targets=$(cargo +nightly fuzz list)
scratch=$(mktemp -d)
trap 'rm -rf "$scratch"' EXIT
status=0
for t in $targets; do
  mkdir -p "$scratch/$t"
  log="$scratch/$t.log"
  if cargo +nightly fuzz run "$t" "$scratch/$t" "fuzz/corpus/$t" -- \
      -max_total_time="$secs" -rss_limit_mb=2048 -timeout=10 >"$log" 2>&1; then
    runs=$(grep -Eo 'Done [0-9]+ runs in [0-9]+ second' "$log" | tail -1 || true)
    echo "fuzz-smoke: $t: ${runs:-finished}, no crash"
  else
    echo "fuzz-smoke: $t FAILED; last lines:"
    tail -30 "$log"
    status=1
  fi
done
exit $status
