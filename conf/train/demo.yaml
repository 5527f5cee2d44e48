# A few hundred iterations (make demo, the accuracy-cost sweep's default): minutes on 2 cores.
defaults:
  - paper
  - _self_

iterations: 300
batch_size: 2
checkpoint_every: 100
validate_every: 100
shuffle_buffer: 64
