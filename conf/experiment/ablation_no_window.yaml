# @package _global_
# Table 2 "w/o window": a(x_i, x) = 1 in eq. 7.
defaults:
  - override /model: cconv

model:
  window: none
tracking:
  run_name: ablation_no_window
