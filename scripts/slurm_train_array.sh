#!/usr/bin/env bash
# A SLURM job array over a library of maps: one task per map, through nenv's per-map contract
# (docs/batch.md). Each task trains the map of index $SLURM_ARRAY_TASK_ID (from 0); a done map is
# skipped, so resubmitting the array after a failure or a pre-emption redoes only what is missing.
# Size the array from the list:  N=$(nenv train maps.txt --out lib --config fast --list | wc -l)
#   sbatch --array=0-$((N-1)) scripts/slurm_train_array.sh maps.txt lib
# then merge (the same recipe arguments: they key the folders):
#   nenv train maps.txt --out lib --config fast --summary
#SBATCH --job-name=nenv-train
#SBATCH --cpus-per-task=1
#SBATCH --mem=3G
#SBATCH --time=00:30:00
set -euo pipefail
nenv train "$1" --out "$2" --config "${CONFIG:-fast}" --quiet
