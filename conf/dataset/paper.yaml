# @package _global_
# The paper's set: 200 train + 20 test scenes of 16 s at 50 Hz, simulated as its data was
# (solver=dlf2020: docs/ground-truth.md) in its material (scene=paper: Bender-Koschier 2017
# viscosity 0.01). Hours per scene: scale out with submitit.
defaults:
  - /dataset/default@dataset
  - override /solver: dlf2020
  - override /scene: paper
  - _self_

dataset:
  name: paper
  num_train: 200
  num_valid: 0
  num_test: 20
  duration: 16.0
