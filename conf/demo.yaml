# lfcc demo (make demo): the whole pipeline on the small demo preset: data, then each
# experiment trained and evaluated, then Table 1 and Table 2.
defaults:
  - schema_demo
  - common
  - scene: demo
  - solver: default
  - dataset: demo
  - model: cconv
  - train: demo
  - eval: default
  - _self_

experiments: [default, ablation_no_window, ablation_no_interpolation, ablation_naive_loss]
