# @package _global_
# A small viscosity set for a 2-core machine (lfcc estimate's default): 40 train scenes of 2 s
# and the paper's 5 test sequences of 100 frames that differ only in viscosity (Table 3).
defaults:
  - /dataset/default@dataset
  - override /scene: viscosity_small
  - _self_

# CFL steps up to 1 ms: with the viscosity really applied (0.05-0.17), 4 of 45 scenes blew up
# under the default's 5 ms (energy +150-470 % within 0.6 s).
solver:
  cfl_max_dt: 0.001

dataset:
  name: viscosity_small
  num_train: 40
  num_valid: 0
  num_test: 0
  duration: 2.0
  viscosity_sweep: [0.044, 0.127, 0.174, 0.233, 0.269]
