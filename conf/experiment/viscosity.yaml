# @package _global_
# Viscosity as a 5th input feature, trained on dataset=viscosity.
defaults:
  - override /dataset: viscosity

model:
  use_viscosity: true
tracking:
  run_name: viscosity
