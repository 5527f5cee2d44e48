# The paper's scene distribution (reference-notes §5) with its material: viscosity 0.01 by Bender & Koschier 2017,
# with the reference data script's solver limits (viscoMaxIter 200, viscoMaxError 0.05).
defaults:
  - default
  - _self_

effects:
  viscosity:
    method: bender_koschier_2017
    coefficient: [0.01, 0.01]
    boundary_coefficient: null  # Bender-Koschier 2017 has none
    max_iterations: 200
    max_error: 0.05
