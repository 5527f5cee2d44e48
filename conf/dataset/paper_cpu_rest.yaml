# @package _global_
# paper_cpu's scenes run on to 5 s, so that half of a scene's frames hold fluid settling and at rest:
# 2-s scenes are nearly all splash, and a model trained on them never learns to hold a resting pool
# still (docs/training.md). Fewer scenes than paper_cpu, for about the same DFSPH time: ~30 min on 2 cores.
defaults:
  - paper_cpu
  - _self_

dataset:
  name: paper_cpu_rest
  num_train: 24
  num_valid: 2
  num_test: 2
  duration: 5.0
