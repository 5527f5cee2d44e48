# @package _global_
# Held-out test scenes for the whole-sequence protocol: 16 s of the paper's regime (a splash, then fluid
# coming to rest) at paper_cpu's body sizes, for models trained on paper_cpu or paper_cpu_rest.
# Seeded apart: a scene's seed comes from dataset.seed and its index over all splits, so at seed 0 these
# four would be paper_cpu's first four training scenes run longer. About 25 min on 2 cores.
defaults:
  - paper
  - _self_

dataset:
  name: paper_test16
  seed: 16
  num_train: 0
  num_valid: 0
  num_test: 4
  duration: 16.0
scene:
  scale: [0.5, 0.7]
