#!/bin/bash
# The README's robustness campaign (maze, window and over_under × the six conditions of
# docs/cluster/robustness_cases.json × SEEDS seeds, 1 mm mocap noise so that seeds differ) as a
# Slurm job array: one shard per array task, then a merge job that waits for every task.
#
# From the repository root, with quadpilot on PATH (or QUADPILOT=target/release/quadpilot):
#
#     bash docs/cluster/slurm_robustness.sbatch           # submits the array and the merge job
#
# which is, by hand:
#
#     jid=$(sbatch --parsable docs/cluster/slurm_robustness.sbatch)
#     sbatch --dependency=afterany:${jid%%;*} --wrap "bash docs/cluster/slurm_robustness.sbatch merge"
#
# Each task writes out/robustness/shard-$SLURM_ARRAY_TASK_ID/ (runs.jsonl, shard.json, its
# tables); the merge writes out/robustness/batch.{csv,md}, the tables one machine would write
# (`bash docs/cluster/slurm_robustness.sbatch local` flies the whole campaign here, unsharded).
# quadpilot takes its shard from the environment: shard SLURM_ARRAY_TASK_ID − SLURM_ARRAY_TASK_MIN
# (over SLURM_ARRAY_TASK_STEP) of SLURM_ARRAY_TASK_COUNT, so --array may start anywhere (1-16
# works as well as 0-15) but must be a range. The merge runs afterany, not afterok: a task whose
# runs failed exits 1, and the merged table is where that shows; a task that never finished is
# a missing-runs error from the merge.
#
# Settings (environment, passed on to the tasks: sbatch exports it by default):
#   QUADPILOT  the binary (default: quadpilot)
#   OUT        output directory (default: out/robustness)
#   SEEDS      seeds per mission and condition (default: 10; 3 × 6 × 10 = 180 runs)
#
#SBATCH --job-name=qp-robustness
#SBATCH --array=0-15
#SBATCH --ntasks=1
#SBATCH --cpus-per-task=2
#SBATCH --time=00:20:00
#SBATCH --output=slurm-%A_%a.out

set -euo pipefail

QUADPILOT=${QUADPILOT:-quadpilot}
OUT=${OUT:-out/robustness}
SEEDS=${SEEDS:-10}

# The campaign: the same on every task, or the shards would not merge (quadpilot checks).
campaign() {
    "$QUADPILOT" batch missions/maze.json missions/window.json missions/over_under.json \
        --cases docs/cluster/robustness_cases.json --seeds "$SEEDS" --mocap-noise-mm 1 \
        ${SLURM_CPUS_PER_TASK:+--jobs $SLURM_CPUS_PER_TASK} -q "$@"
}

case "${1:-}" in
merge)
    exec "$QUADPILOT" merge "$OUT"/shard-* --out "$OUT"
    ;;
local)
    campaign --out "$OUT"
    exit
    ;;
esac

if [ -z "${SLURM_ARRAY_TASK_ID:-}" ]; then
    # Not an array task: submit the array, then the merge after it.
    script=$(realpath "$0")
    jid=$(sbatch --parsable "$script")
    jid=${jid%%;*}
    sbatch --parsable --dependency=afterany:"$jid" --job-name=qp-robustness-merge \
        --output=slurm-%j-merge.out --wrap "bash '$script' merge"
    exit
fi

# An array task: one shard.
campaign --out "$OUT/shard-$SLURM_ARRAY_TASK_ID"
