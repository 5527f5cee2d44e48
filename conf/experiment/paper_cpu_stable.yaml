# @package _global_
# Issue 33's combination for stability: paper-cpu-rest-v1's recipe (batch 2, 3,600 iterations, the data that
# comes to rest, input noise of 0.5 mm) with a training horizon of 3 learned steps, so the loss also sees the
# network's own drift over a longer stretch. About 1.5x the cost of a 2-step iteration: ~90 min on one core.
# Killed, it resumes exactly.
defaults:
  - paper_cpu_rest
  - _self_

train:
  horizon: 3
tracking:
  run_name: paper_cpu_stable
