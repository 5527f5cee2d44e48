# Varying viscosity for material estimation (paper: 0.01-0.3), sampled per scene.
defaults:
  - default
  - _self_

effects:
  viscosity:
    method: weiler_2018
    coefficient: [0.01, 0.3]
    boundary_coefficient: 0.0
