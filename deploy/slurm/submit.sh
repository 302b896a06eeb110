#!/bin/sh
# Describes one side of a dataset on a Slurm cluster in N shards and merges them:
# a fit job (a technique's learned state, once, into the shared artifact store), then an array
# of N shard tasks once it succeeded, then the merge once they all did.
#
#   deploy/slurm/submit.sh N MERGED.npy
#
# with VPR_DATASET, VPR_SIDE, VPR_TECHNIQUE, VPR_SHARDS_DIR (and VPR_DESCRIBE_ARGS, VPR) as
# ../describe-shard.sh reads them, and VPR_ARTIFACTS on storage every node shares. Run from the
# repository (or set VPR_DEPLOY to the deploy folder). VPR_SBATCH_ARGS go to every sbatch
# (`--partition=…`); VPR_WAIT=1 waits for the merge (and so for everything) to end.
set -eu

[ $# -eq 2 ] || { echo "usage: $0 N MERGED.npy" >&2; exit 2; }
count=$1
merged=$2
case $count in
    '' | *[!0-9]* | 0*) echo "$0: N must be a whole number from 1, not '$count'" >&2; exit 2 ;;
esac
# Slurm refuses arrays past its MaxArraySize (1001 by default); ask the cluster's admins, or
# describe in several submissions of fewer shards each.

# A word for the shell that runs --wrap: single-quoted, its own quotes escaped.
quote() {
    printf "'%s'" "$(printf '%s' "$1" | sed "s/'/'\\\\''/g")"
}
deploy=${VPR_DEPLOY:-$(cd "$(dirname "$0")/.." && pwd)}
vpr=${VPR:-vpr}
: "${VPR_DATASET:?}" "${VPR_SIDE:?}" "${VPR_TECHNIQUE:?}" "${VPR_SHARDS_DIR:?}"
export VPR_DEPLOY="$deploy" VPR_SHARD_COUNT="$count"

# shellcheck disable=SC2086 # VPR_SBATCH_ARGS and VPR_DESCRIBE_ARGS are lists on purpose.
fit=$(sbatch --parsable --export=ALL ${VPR_SBATCH_ARGS:-} --job-name=vpr-fit \
    --output=vpr-fit-%j.out --wrap "$(quote "$vpr") describe --dataset $(quote "$VPR_DATASET") \
    --side $(quote "$VPR_SIDE") --technique $(quote "$VPR_TECHNIQUE") --fit-only ${VPR_DESCRIBE_ARGS:-}")
# --parsable prints `id;cluster` on a federation: the dependencies take the id.
fit=${fit%%;*}
# shellcheck disable=SC2086
array=$(sbatch --parsable --export=ALL ${VPR_SBATCH_ARGS:-} --dependency="afterok:$fit" --kill-on-invalid-dep=yes \
    --array="0-$((count - 1))" "$deploy/slurm/describe.sbatch")
array=${array%%;*}
wait_flag=
[ "${VPR_WAIT:-0}" = 1 ] && wait_flag=--wait
# shellcheck disable=SC2086
sbatch --parsable --export=ALL ${VPR_SBATCH_ARGS:-} --dependency="afterok:$array" --kill-on-invalid-dep=yes $wait_flag \
    --job-name=vpr-merge --output=vpr-merge-%j.out \
    --wrap "$(quote "$vpr") index merge $(quote "$VPR_SHARDS_DIR") --out $(quote "$merged")"
