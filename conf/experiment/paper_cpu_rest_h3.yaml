# @package _global_
# Issue 33's combination for stability (models/paper-cpu-rest-h3-v1.md): paper-cpu-rest-v1's recipe (batch 2,
# 3,600 iterations, data that comes to rest, input noise of 0.5 mm) with a training horizon of 3 learned steps,
# so the loss also sees the network's own drift over a longer stretch. A 3-step iteration costs ~1.5x a 2-step
# one: 95 min on one core at load 2 (docs/stability.md). Killed, it resumes exactly.
defaults:
  - paper_cpu_rest
  - _self_

train:
  horizon: 3
tracking:
  run_name: paper_cpu_rest_h3
