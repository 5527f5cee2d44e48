# Baseline: PCNN convolutions (Wang et al. 2018) in the same architecture.
defaults:
  - cconv
  - _self_

name: pcnn
