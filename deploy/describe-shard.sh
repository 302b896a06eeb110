#!/bin/sh
# One shard of a sharded `vpr describe`: the task a scheduler's array runs, its index from the
# scheduler (Slurm's SLURM_ARRAY_TASK_ID, Kubernetes' JOB_COMPLETION_INDEX) or VPR_SHARD_INDEX.
#
#   VPR_DATASET      the dataset folder, as every task sees it
#   VPR_SIDE         ref or query
#   VPR_TECHNIQUE    the technique's manifest name
#   VPR_SHARDS_DIR   the shards folder every task writes into (shared storage)
#   VPR_SHARD_COUNT  how many shards (Slurm: defaults to the array's task count)
#   VPR_DESCRIBE_ARGS  more arguments for `vpr describe`, split on spaces (`--set size=128`)
#   VPR              the vpr program (default: vpr on PATH)
#
# The artifact store (VPR_ARTIFACTS) must be the one the fit (`vpr describe --fit-only`) wrote
# into, since a shard never learns. Running a task again resumes it, or does nothing when done.
set -eu

: "${VPR_DATASET:?set VPR_DATASET to the dataset folder}"
: "${VPR_SIDE:?set VPR_SIDE to ref or query}"
: "${VPR_TECHNIQUE:?set VPR_TECHNIQUE to the technique}"
: "${VPR_SHARDS_DIR:?set VPR_SHARDS_DIR to the shards folder}"

if [ -n "${SLURM_ARRAY_TASK_ID:-}" ]; then
    # An array may start anywhere (--array=1-7): the shard is the task's place in it, which
    # only a contiguous range gives.
    if [ "${SLURM_ARRAY_TASK_STEP:-1}" != 1 ]; then
        echo "describe-shard.sh: the job array must be a contiguous range (--array=0-N), not stepped or a list" >&2
        exit 2
    fi
    index=$((SLURM_ARRAY_TASK_ID - ${SLURM_ARRAY_TASK_MIN:-0}))
    count=${VPR_SHARD_COUNT:-${SLURM_ARRAY_TASK_COUNT:?not in a Slurm job array}}
elif [ -n "${JOB_COMPLETION_INDEX:-}" ]; then
    index=$JOB_COMPLETION_INDEX
    count=${VPR_SHARD_COUNT:?set VPR_SHARD_COUNT to the completions of the Job}
else
    index=${VPR_SHARD_INDEX:?no scheduler index: set VPR_SHARD_INDEX}
    count=${VPR_SHARD_COUNT:?set VPR_SHARD_COUNT}
fi

# VPR_DESCRIBE_ARGS is split on spaces on purpose, but never glob-expanded.
set -f
# shellcheck disable=SC2086
exec "${VPR:-vpr}" describe --dataset "$VPR_DATASET" --side "$VPR_SIDE" \
    --technique "$VPR_TECHNIQUE" --shard "$index/$count" --out "$VPR_SHARDS_DIR" \
    ${VPR_DESCRIBE_ARGS:-}
