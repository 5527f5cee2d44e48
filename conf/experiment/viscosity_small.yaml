# @package _global_
# Viscosity as a 5th input feature on the small viscosity set (dataset=viscosity_small): about an
# hour on 2 cores in the background; `lfcc estimate +experiment=viscosity_small` then estimates
# the 5 test sequences' viscosities (docs/estimate.md).
defaults:
  - override /dataset: viscosity_small
  - override /train: paper

model:
  use_viscosity: true
train:
  iterations: 5000
  batch_size: 2
  checkpoint_every: 500
  validate_every: 500
  shuffle_buffer: 256
tracking:
  run_name: viscosity_small
