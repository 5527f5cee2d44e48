# @package _global_
# The paper's network (Table 1 "Ours"), trained with whatever train preset is chosen.
defaults:
  - override /model: cconv

tracking:
  run_name: default
