# The CPU recipe, the default (docs/training.md: the study it was chosen from). The paper's network, loss,
# optimiser and schedule shape (x1 to half-way, then halvings), at batch 2 and a budget 2 cores finish: on
# `make data`'s store (2.1-2.6 s a clip on 2 cores) about 1.5-2 hours, announced before it starts.
# Longer runs raise train.iterations (the schedule stretches with it); +experiment=paper uses train=paper.
defaults:
  - paper
  - _self_

iterations: 1200
batch_size: 2
checkpoint_every: 100
validate_every: 200
shuffle_buffer: 256
