#!/usr/bin/env bash
# Bit-identity check across a refactor: runs every configs/runs/ example that wrote frames
# before the change with an OLD and a NEW relume binary, each into its own directory (via --sink, so
# both resolve the path the same way), and compares every output file byte for byte (EXR: the
# header's attributes as a set, then every byte after the header; see tools/same_output.py).
#
#   tools/compare_runs.sh OLD_BINARY NEW_BINARY
#
# Needs the captures of configs/runs/README.md (target/capture-head, target/capture-tracked).
# Prints one line per run file and exits 1 on any difference.
set -euo pipefail
old=$1 new=$2
cd "$(dirname "$0")/.."
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
status=0
for spec in "offline-highspeed.toml exr-piz" "replay-test.toml exr" "rotated-em-animation.toml png"; do
  set -- $spec
  run=configs/runs/$1 kind=$2
  for who in old new; do
    bin=${!who}
    "$bin" process "$run" --sink "$kind:$out/$who-$1" >/dev/null 2>"$out/$who-$1.log" ||
      { echo "$1: $who binary failed: $(tail -1 "$out/$who-$1.log")"; status=1; continue 2; }
  done
  n=$(ls "$out/old-$1" | wc -l)
  if python3 tools/same_output.py "$out/old-$1" "$out/new-$1" >"$out/diff-$1" && [ "$n" -gt 0 ]; then
    echo "$1: $n frames, bit-identical (pixels and attributes; EXR attribute order aside)"
  else
    echo "$1: DIFFERENT ($(wc -l <"$out/diff-$1") of $n files): $(head -3 "$out/diff-$1" | tr '\n' ' ')"
    status=1
  fi
done
exit $status
