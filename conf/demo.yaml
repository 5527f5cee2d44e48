# lfcc demo (make demo): the whole pipeline on the small demo preset.
defaults:
  - schema_demo
  - common
  - scene: demo
  - solver: default
  - dataset: demo
  - model: cconv
  - train: default
  - eval: default
  - experiment: demo
  - _self_

stage: demo
