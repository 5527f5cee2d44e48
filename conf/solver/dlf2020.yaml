# The solver settings of the paper's data (DLF's create_physics_scenes.py on the SPlisHSPlasH of
# 2019), as far as pysplishsplash 2.19 can reproduce them; every difference is in docs/ground-truth.md.
# Pair it with scene=paper (Bender-Koschier 2017 viscosity 0.01); dataset=paper does both.
defaults:
  - default
  - _self_

time_step: fixed
dt: 0.001
max_error: 0.01
max_error_v: 0.1
boundary: akinci_2012  # the 2019 default: DLF's scenes set no boundary method
rest_volume: 0.8  # the 2019 FluidModel::initMasses: mass = 0.8 (2r)^3 density0
timeout_s: 21600.0  # 16-s scenes with the implicit viscosity solver take hours
