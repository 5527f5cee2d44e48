# The viscosity range of scene=viscosity in small scenes (one or two bodies, at most 4,000
# particles), so a 2-core machine can simulate and train on it in about an hour.
defaults:
  - viscosity
  - _self_

bodies: [1, 2]
scale: [0.4, 0.6]
max_particles: 4000
