# @package _global_
# The full 50,000-iteration recipe on the paper's data set, for a GPU.
defaults:
  - override /dataset: paper
  - override /train: paper

train:
  iterations: 50000
  device: cuda
tracking:
  run_name: paper
