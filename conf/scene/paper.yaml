# The paper's scene distribution (NOTES §5) with its material: viscosity 0.01 by Bender & Koschier 2017.
defaults:
  - default
  - _self_

effects:
  viscosity:
    method: bender_koschier_2017
    coefficient: [0.01, 0.01]
    boundary_coefficient: 0.0
