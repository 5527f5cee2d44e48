# Faster default: CFL time step up to 5 ms (about 3x cheaper than fixed 1 ms; NOTES §9
# gives its restart error, 1.65 / 4.55 mm against 0.60 / 1.65 mm for fixed 1 ms).
time_step: cfl
dt: 0.001
cfl_max_dt: 0.005
cfl_factor: 0.5
max_error: 0.05
max_error_v: 0.1
max_iterations: 100
max_iterations_v: 100
boundary: nogina_sellan_2026
map_resolution: [20, 40, 20]
threads: 1
timeout_s: 1800.0
