# Varying viscosity (0.01-0.3) for material estimation, plus 5 test scenes that differ
# only in viscosity. Use with scene.effects.viscosity.coefficient=[0.01,0.3].
defaults:
  - default
  - _self_

name: viscosity
num_train: 200
num_valid: 0
num_test: 0
duration: 16.0
viscosity_sweep: [0.044, 0.127, 0.174, 0.233, 0.269]
