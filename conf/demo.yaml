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
  - _self_

stage: demo
