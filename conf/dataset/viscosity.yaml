# @package _global_
# Varying viscosity (0.01-0.3, through scene=viscosity) for material estimation, plus 5 test
# scenes that share one scene and differ only in viscosity.
defaults:
  - /dataset/default@dataset
  - override /scene: viscosity
  - _self_

dataset:
  name: viscosity
  num_train: 200
  num_valid: 0
  num_test: 0
  duration: 16.0
  viscosity_sweep: [0.044, 0.127, 0.174, 0.233, 0.269]
