# @package _global_
# A few hundred iterations on the demo data set: `lfcc train +experiment=demo`.
defaults:
  - override /dataset: demo
  - override /train: demo

tracking:
  run_name: demo
