# @package _global_
# The paper's network with the reference training recipe.
defaults:
  - override /model: cconv
  - override /train: default
