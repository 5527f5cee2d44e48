# lfcc estimate: viscosity by backpropagation through a trained model (the paper's Table 3).
defaults:
  - schema_estimate
  - common
  - scene: default
  - solver: default
  - dataset: default
  - model: cconv
  - train: cpu
  - estimate: default
  - _self_
