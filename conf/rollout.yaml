# lfcc rollout: the learned simulator on a scene (rollout.scene), exported and rendered;
# with +suite=stability, the hard-case stability suite (docs/stability.md).
defaults:
  - schema_rollout
  - common
  - scene: default
  - solver: default
  - dataset: default
  - model: cconv
  - train: cpu
  - rollout: default
  - _self_
