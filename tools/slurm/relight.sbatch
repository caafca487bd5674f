#!/usr/bin/env bash
# tools/slurm/relight.sbatch — one chunk of a relume plan per Slurm array task.
#
#   relume plan RUN.toml --chunks K --out PLAN/          # once, on any node
#   sbatch --array=0-$((K-1))%P tools/slurm/relight.sbatch RUN.toml PLAN/
#   relume plan --verify PLAN/                           # after the array; prints reruns
#
# `--array=0-(K-1)` makes task i run chunk i. The `%P` suffix throttles the array: at most P tasks
# run at once (e.g. `%16` to bound the load on shared storage or leave a shared partition room;
# without it Slurm starts as many as fit). Rerun failed chunks with `--array=2,5` (the list
# `relume plan --verify` prints). A rerun skips steps already written and verified.
#
# Paths are taken relative to the submission directory (sbatch's default working directory);
# the run file's own paths are relative to the run file. Set RELUME to the binary if `relume` is
# not on PATH on the compute nodes. Give each task the CPUs the run file's `[output] workers`
# uses (the relight workers, plus a thread for the source and one for the demuxer).
#SBATCH --job-name=relume-relight
#SBATCH --cpus-per-task=2
#SBATCH --output=relume-%A_%a.log
set -euo pipefail
: "${SLURM_ARRAY_TASK_ID:?submit as a job array: sbatch --array=0-(K-1) tools/slurm/relight.sbatch RUN.toml PLAN/}"
[ $# -eq 2 ] || { echo "usage: sbatch --array=0-(K-1)[%P] relight.sbatch RUN.toml PLAN/" >&2; exit 2; }
# exec: scancel's SIGTERM reaches relume itself, which stops cleanly and records the chunk as
# stopped in PLAN/chunk-i.json (finished steps are kept; the rerun does the rest).
exec "${RELUME:-relume}" process "$1" --plan "$2" --chunk "$SLURM_ARRAY_TASK_ID"
