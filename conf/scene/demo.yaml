# Small scenes for make demo and the tests: one or two small bodies.
defaults:
  - default
  - _self_

bodies: [1, 2]
scale: [0.35, 0.5]
max_particles: 8000
