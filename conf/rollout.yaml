# lfcc rollout: the learned simulator on a scene, exported.
defaults:
  - schema_rollout
  - common
  - scene: default
  - solver: default
  - dataset: default
  - model: cconv
  - train: default
  - eval: default
  - _self_

stage: rollout
