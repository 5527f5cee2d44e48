#!/usr/bin/env bash
# The CPU-recipe study of docs/training.md: recipes trained on `lfcc data dataset=paper_cpu`, one thread
# each, at one budget of core-hours, then evaluated on its test split beside the published weights.
# Resumable: rerun it and finished runs are skipped, killed ones resume from their last checkpoint.
#   LFCC_ROOT=/data/lfcc bash docs/training/study.sh            # every recipe, one after the other
#   LFCC_ROOT=/data/lfcc bash docs/training/study.sh b1 b4       # some of them
set -euo pipefail
LFCC=${LFCC:-lfcc}
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
# label: the overrides that make the recipe. Iterations fill about 12 minutes on one core of the study's
# host (1.2-1.3 s an iteration at batch 2, `lfcc train`'s announcement), 2,200 samples; 6 validations each
declare -A RECIPES=(
  [paper-b16]="train=paper train.iterations=70 train.validate_every=12 train.checkpoint_every=12"
  [b1]="train.batch_size=1 train.iterations=1100 train.validate_every=184 train.checkpoint_every=92"
  [b2]="train.batch_size=2 train.iterations=550 train.validate_every=92 train.checkpoint_every=46"
  [b4]="train.batch_size=4 train.iterations=275 train.validate_every=46 train.checkpoint_every=23"
  [b2-cosine]="train.batch_size=2 train.iterations=550 train.validate_every=92 train.checkpoint_every=46 train.lr_schedule=cosine"
  [b2-lr2e-3]="train.batch_size=2 train.iterations=550 train.validate_every=92 train.checkpoint_every=46 train.lr=2e-3"
)
labels=("$@")
[ ${#labels[@]} -gt 0 ] || labels=(paper-b16 b1 b2 b4 b2-cosine b2-lr2e-3)
for label in "${labels[@]}"; do
  # shellcheck disable=SC2086
  $LFCC train +experiment=paper_cpu tracking.run_name=study-$label ${RECIPES[$label]}
  $LFCC eval +experiment=paper_cpu tracking.run_name=study-$label
done
