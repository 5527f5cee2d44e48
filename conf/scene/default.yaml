# The distribution scenes are sampled from (NOTES §5). Effects absent (null) are off.
containers: [box, box_small, slanted_x, slanted_diagonal, curved_valley, bowl, bumpy, waves, ramp_step, cylinder]
shapes: [cube, sphere, torus, cone, cylinder]
obj_files: []
bodies: [1, 3]
scale: [0.5, 1.5]
velocity_xz: 2.0
velocity_y: 0.5
particle_radius: 0.025
density: 1000.0
max_particles: 60000
effects:
  viscosity:
    method: weiler_2018
    coefficient: [0.01, 0.01]
    boundary_coefficient: 0.0
  surface_tension: null
  vorticity: null
  drag: null
