# Faster default: CFL time step up to 5 ms (NOTES §9 gives its restart error, 1.65 / 4.55 mm
# against 0.60 / 1.65 mm for fixed 1 ms; cheaper where the fluid is calm).
time_step: cfl
dt: 0.001
cfl_max_dt: 0.005
cfl_factor: 0.5
# 0.01 %: the solver's own default, what every scene before the DFSPH block was read ran; 0.05 %
# (the old value, never applied until then) blew up a demo scene under CFL 5 ms (energy +352 %)
max_error: 0.01
max_error_v: 0.1
max_iterations: 100
max_iterations_v: 100
boundary: nogina_sellan_2026
map_resolution: [20, 40, 20]
threads: 1
timeout_s: 1800.0
# A scene fails ground truth when it blows up. Measured (README, Data): in 15 scenes of the
# default and demo presets (solver default and dlf2020) no particle left the container and energy
# rose at most 34 % above frame 0's (impact splashes); a vorticity-confinement scene whose particles
# flew at 23 m/s gained 354 %.
max_outside_fraction: 0.01  # of the particles, in any frame (as lfcc data verify)
max_energy_gain: 1.0        # kinetic + potential (above the container's lowest point) over frame 0's
