# @package _global_
# A few hundred iterations on the demo data set (make demo).
defaults:
  - override /dataset: demo

train:
  iterations: 300
  batch_size: 2
  checkpoint_every: 100
  validate_every: 100
  shuffle_buffer: 64
tracking:
  run_name: demo
