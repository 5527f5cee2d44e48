# lfcc data / scenes / groundtruth / shard: stages 1-3.
defaults:
  - schema_data
  - common
  - scene: default
  - solver: default
  - dataset: default
  - _self_
