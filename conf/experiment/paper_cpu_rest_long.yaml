# @package _global_
# paper_cpu_rest's recipe run 1.5x as long (5,400 iterations at batch 2; the reference schedule keeps its
# shape, so the learning rate holds at 1e-3 for 2,700 of them): paper-cpu-rest-v1's curve stopped falling
# only once the rate decayed (docs/training.md). About 2 h 10 min on one core at load 2-5; killed, it resumes exactly.
defaults:
  - paper_cpu_rest
  - _self_

train:
  iterations: 5400
tracking:
  run_name: paper_cpu_rest_long
