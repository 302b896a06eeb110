#!/bin/sh
# A Slurm job array of `vpr describe` shards: one task per shard (see ../describe-shard.sh for
# the variables). Submitted by submit.sh after the fit; by hand:
#
#   sbatch --array=0-6 --export=ALL deploy/slurm/describe.sbatch
#
#SBATCH --job-name=vpr-describe
#SBATCH --cpus-per-task=2
#SBATCH --output=vpr-describe-%A_%a.out
set -eu
# sbatch runs a copy of this script from its spool, so the deploy folder is found from where
# the job was submitted (or VPR_DEPLOY).
exec sh "${VPR_DEPLOY:-${SLURM_SUBMIT_DIR:?}/deploy}/describe-shard.sh"
