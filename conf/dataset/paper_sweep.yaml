# @package _global_
# Test scenes of the paper's regime (its sampler, material and solver: dataset=paper), short and at most
# 10k fluid particles, for the paper-regime accuracy-cost sweep: `lfcc data dataset=paper_sweep`, then
# `lfcc report +sweep=paper` (it keeps the scenes of 3-10k particles). Seeded as every data set.
defaults:
  - paper
  - _self_

dataset:
  name: paper_sweep
  num_train: 0
  num_valid: 0
  num_test: 6
  duration: 2.0
scene:
  max_particles: 10000
