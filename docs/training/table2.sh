#!/usr/bin/env bash
# Table 2 at one shared CPU budget (docs/training.md): the paper's network and its three ablations, each
# trained by the CPU recipe (train=cpu, batch 2) for the same iterations on `lfcc data dataset=paper_cpu`,
# one thread each, then evaluated on that data set's test split.
# Resumable: rerun it and finished runs are skipped, killed ones resume from their last checkpoint.
#   LFCC_ROOT=/data/lfcc bash docs/training/table2.sh                       # all four, one after the other
#   LFCC_ROOT=/data/lfcc bash docs/training/table2.sh ablation_no_window     # some of them
set -euo pipefail
LFCC=${LFCC:-lfcc}
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
# 1,800 iterations: about 35 minutes on one core of the study's host, half the shipped model's budget.
BUDGET="train.iterations=${ITERATIONS:-1800} train.validate_every=300 train.checkpoint_every=100"
experiments=("$@")
[ ${#experiments[@]} -gt 0 ] || experiments=(default ablation_no_window ablation_no_interpolation ablation_naive_loss)
for experiment in "${experiments[@]}"; do
  # shellcheck disable=SC2086
  $LFCC train +experiment=$experiment dataset=paper_cpu tracking.run_name=table2-$experiment $BUDGET
  $LFCC eval +experiment=$experiment dataset=paper_cpu tracking.run_name=table2-$experiment
done
