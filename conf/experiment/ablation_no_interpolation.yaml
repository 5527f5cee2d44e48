# @package _global_
# Table 2 "w/o interpolation": nearest filter tap instead of trilinear interpolation.
defaults:
  - override /model: cconv

model:
  interpolation: nearest
tracking:
  run_name: ablation_no_interpolation
