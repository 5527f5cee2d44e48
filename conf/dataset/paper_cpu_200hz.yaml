# @package _global_
# paper_cpu's first 24 training scenes (and 2 + 2 more) written at 200 Hz: the same 1-ms DFSPH steps, a frame
# every 5 ms, so clips at frame strides 1, 2 and 4 hold learned steps of 5, 10 and 20 ms, for a network that
# takes its time step as an input and splits fast frames into sub-steps (+experiment=paper_cpu_substeps,
# docs/stability.md). About 15 min on 2 cores; 4x paper_cpu's frames a scene on disk.
defaults:
  - paper_cpu
  - _self_

dataset:
  name: paper_cpu_200hz
  num_train: 24
  num_valid: 2
  num_test: 2
  fps: 200
