# The paper's network (NOTES §1).
name: cconv
kernel_size: [4, 4, 4]
channels: [32, 64, 64, 3]
particle_radius: 0.025
radius_scale: 1.5
interpolation: linear
mapping: ball_to_cube_volume_preserving
align_corners: true
window: poly6
normalize: false
use_viscosity: false
pcnn_hidden: 32
