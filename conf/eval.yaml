# lfcc eval: stage 5 (Table 1/2 metrics, rollouts, timing).
defaults:
  - schema_eval
  - common
  - scene: default
  - solver: default
  - dataset: default
  - model: cconv
  - train: cpu
  - eval: default
  - _self_
