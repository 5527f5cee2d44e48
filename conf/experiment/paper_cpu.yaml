# @package _global_
# The shipped model paper-cpu-v1 (models/paper-cpu-v1.md): the paper's network trained by the CPU recipe
# (batch 2, the reference schedule's shape) for 3,600 iterations on the paper-regime CPU data set
# (`lfcc data dataset=paper_cpu`); 66-80 min on one core (docs/training.md). Killed, it resumes exactly.
defaults:
  - override /dataset: paper_cpu
  - override /model: cconv

train:
  iterations: 3600
  validate_every: 300
tracking:
  run_name: paper_cpu
