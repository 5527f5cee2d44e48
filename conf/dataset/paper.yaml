# The paper's set: 200 train + 20 test scenes of 16 s at 50 Hz (hours; scale out with submitit).
defaults:
  - default
  - _self_

name: paper
num_train: 200
num_valid: 0
num_test: 20
duration: 16.0
