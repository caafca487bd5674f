#!/usr/bin/env bash
# tools/slurm/ci-test.sh — relume on a real (single-node) Slurm cluster, for CI.
#
#   apt-get install -y slurm-wlm munge      # Debian bookworm packages
#   cargo build --release && tools/slurm/ci-test.sh
#
# 1. Starts slurmctld + slurmd on localhost (tools/slurm/start-local-slurm.sh).
# 2. Records an 840-frame capture (`relume capture`, 32x32 pixels, tracking frames), processed
#    with the sliding demux, the tracking-frame phase lock on unlabelled frames and the
#    whole-sequence smoother; one single `relume process` run is the reference.
# 3. Plans 4 chunks, submits them as a job array, waits; `relume plan --verify` must pass and the
#    merged output must be bit-identical to the reference (tools/same_output.py).
# 4. Runs the array again from scratch, cancels one task mid-way (scancel), checks that --verify
#    fails and names that chunk, resubmits only that chunk, and checks bit-identity again.
#
# Every failure, including a cluster that does not start, exits non-zero with a reason: this test
# never passes without having run on Slurm.
set -euo pipefail
ROOT=$(cd "$(dirname "$0")/../.." && pwd)
RELUME=${RELUME:-$ROOT/target/release/relume}
fail() { echo "slurm ci: FAILED: $*" >&2; exit 1; }
step() { echo "slurm ci: $*" >&2; }
[ -x "$RELUME" ] || fail "$RELUME not built (cargo build --release)"
export RELUME
export RUST_BACKTRACE=0   # error lines, not backtraces, in the CI log

conf=$("$ROOT/tools/slurm/start-local-slurm.sh") || fail "Slurm did not start (see the lines above)"
eval "$conf"
[ -n "${SLURM_CONF:-}" ] || fail "start-local-slurm.sh printed no SLURM_CONF"

W=$(mktemp -d /var/tmp/relume-slurm-ci.XXXXXX)
cd "$W"
step "working in $W"
sed 's/^width = .*/width = 32/; s/^height = .*/height = 32/' "$ROOT/configs/scenes/sphere.toml" > small.toml
"$RELUME" capture --scene small.toml --frames 840 --tracking-period 21 --no-exr --out rec 2>/dev/null \
  || fail "relume capture"
# Stalls (a slow disk) inside chunk 2's frames make that task last a few seconds, so it can be
# cancelled mid-way; they change no output.
stalls=$(python3 -c 'print(",".join(f"[{i}, 250]" for i in range(420, 600, 10)))')
cat > run.toml <<TOML
[source]
recording = "rec"
strip_labels = true     # an unlabelled stream: the demuxer locks phase on the tracking frames
[source.faults]
stall = [$stalls]

[basis]
stage = "ls253"
conditions = "9+11"

[demux]
mode = "sliding"
policy = "skip"
phase = "tracking"

[env]
spin_deg_per_s = 30.0

[fit]
temporal = "smoother"
lambda = 1.0

[output]
sink = "exr:out"
workers = 1
TOML

step "reference: one relume process run"
"$RELUME" process run.toml --sink exr:single 2>single.log || { tail single.log >&2; fail "single run"; }
n_single=$(ls single | wc -l)
[ "$n_single" -ge 700 ] || fail "single run wrote only $n_single frames"

step "plan: 4 chunks"
"$RELUME" plan run.toml --chunks 4 --out plan || fail "relume plan"

submit_all() {  # sbatch the 4-chunk array; prints the job id
  sbatch --parsable --array=0-3%4 --cpus-per-task=1 --output="$W/slurm-%A_%a.log" \
    "$ROOT/tools/slurm/relight.sbatch" run.toml plan
}
wait_job() {  # until job $1 has left the queue (at most 10 minutes)
  for _ in $(seq 1200); do
    [ -z "$(squeue -h -j "$1" 2>/dev/null)" ] && return 0
    sleep 0.5
  done
  fail "job $1 still queued after 10 minutes: $(squeue -j "$1")"
}
same() { python3 "$ROOT/tools/same_output.py" single out || fail "$1: merged output differs from the single run"; }

step "run 1: the whole array"
job=$(submit_all) || fail "sbatch"
wait_job "$job"
"$RELUME" plan --verify plan || { cat slurm-*.log >&2; fail "verify after the array"; }
same "array"
step "run 1: $(ls out | wc -l) frames, bit-identical to the single run"

step "run 2: from scratch, chunk 2 cancelled mid-way"
rm -rf out plan/chunk-*.json slurm-*.log
read -r c2a c2b < <(python3 -c 'import json;c=json.load(open("plan/plan.json"))["chunks"][2]["steps"];print(*c)')
job=$(submit_all) || fail "sbatch"
cancelled=""
for _ in $(seq 1200); do
  k=$(python3 -c "import os,sys;print(sum(1 for f in os.listdir('out') if f.endswith('.exr') and $c2a<=int(f.split('.')[1])<$c2b))" 2>/dev/null || echo 0)
  if [ "$k" -ge 10 ]; then
    [ "$k" -lt $((c2b - c2a)) ] || fail "chunk 2 finished ($k steps) before it could be cancelled"
    scancel "${job}_2"; cancelled=$k; break
  fi
  sleep 0.1
done
[ -n "$cancelled" ] || fail "chunk 2 never started writing"
step "cancelled task ${job}_2 after $cancelled of $((c2b - c2a)) steps"
wait_job "$job"
if "$RELUME" plan --verify plan > verify.txt; then cat verify.txt >&2; fail "--verify passed with chunk 2 cancelled"; fi
grep -q "chunk 2" verify.txt || { cat verify.txt >&2; fail "--verify does not name chunk 2"; }
grep -q -- "--array=2 " verify.txt || { cat verify.txt >&2; fail "--verify prints no rerun of chunk 2 alone"; }
cat verify.txt >&2
step "resubmit chunk 2 only"
job=$(sbatch --parsable --array=2 --cpus-per-task=1 --output="$W/slurm-%A_%a.log" \
  "$ROOT/tools/slurm/relight.sbatch" run.toml plan) || fail "sbatch"
wait_job "$job"
"$RELUME" plan --verify plan || fail "verify after the rerun"
resumed=$(python3 -c 'import json;print(json.load(open("plan/chunk-2.json"))["steps"]["resumed"])')
[ "$resumed" -ge "$cancelled" ] || fail "the rerun resumed $resumed steps, $cancelled were written before"
same "rerun"
step "PASSED: 4-chunk array and a cancelled-then-resubmitted chunk are bit-identical to the single run ($n_single frames; rerun resumed $resumed steps)"
cd / && rm -rf "$W"
