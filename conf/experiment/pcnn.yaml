# @package _global_
# Table 1 baseline: PCNN convolutions through the same neighbour lists.
defaults:
  - override /model: pcnn

tracking:
  run_name: pcnn
