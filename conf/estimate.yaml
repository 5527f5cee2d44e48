# lfcc estimate: viscosity by backpropagation through a trained model.
defaults:
  - schema_estimate
  - common
  - scene: default
  - solver: default
  - dataset: default
  - model: cconv
  - train: default
  - eval: default
  - _self_
