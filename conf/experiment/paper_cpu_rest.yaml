# @package _global_
# paper_cpu's recipe (batch 2, 3,600 iterations) on scenes that come to rest (dataset=paper_cpu_rest),
# with GNS input noise of 0.5 mm: the two changes that docs/training.md and docs/stability.md found
# paper-cpu-v1 needing, for fluid at rest and at walls. About an hour on one core; killed, it resumes exactly.
defaults:
  - paper_cpu
  - override /dataset: paper_cpu_rest
  - _self_

train:
  input_noise: 0.0005
tracking:
  run_name: paper_cpu_rest
