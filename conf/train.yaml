# lfcc train [+experiment=NAME]: stage 4.
defaults:
  - schema_train
  - common
  - scene: default
  - solver: default
  - dataset: default
  - model: cconv
  - train: cpu
  - _self_
