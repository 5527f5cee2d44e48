# lfcc bench [bench.target=ops|groundtruth|train]: side-by-side timings.
defaults:
  - schema_bench
  - common
  - scene: default
  - solver: default
  - dataset: default
  - model: cconv
  - bench: default
  - _self_
