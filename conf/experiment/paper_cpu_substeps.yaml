# @package _global_
# Learned sub-stepping (issue 33): paper_cpu's recipe (batch 2, 3,600 iterations) on 200-Hz data, each clip at
# a frame stride of 1, 2 or 4 (steps of 5, 10, 20 ms) and the step's interval an input of the network, so a
# rollout at 50 Hz may split a fast frame into 2-4 learned steps (rollout.substep_fraction=0.5). Validation is
# at the longest stride, 20 ms, as every other model's. About an hour on one core; killed, it resumes exactly.
defaults:
  - paper_cpu
  - override /dataset: paper_cpu_200hz
  - _self_

model:
  time_step_input: true
train:
  frame_strides: [1, 2, 4]
tracking:
  run_name: paper_cpu_substeps
