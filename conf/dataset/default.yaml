# make data: a modest default (tens of scenes, a few simulated seconds each).
name: default
version: 1
seed: 0
num_train: 20
num_valid: 2
num_test: 4
duration: 3.0
fps: 50
store: ${paths.dataset}/${.name}-v${.version}.zarr
interchange: ${paths.root}/interchange/${.name}
export_pad: false  # data export: pad every trajectory to one particle count (type -1)
export_walls: all  # data export: all | reachable (walls within a neighbour radius of the fluid)
frames_per_chunk: 16
viscosity_sweep: []
workers: 2
part: 0
parts: 1
