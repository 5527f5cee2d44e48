# null: the checkpoint this config's training wrote; or a path, runs:/<mlflow run id>, dlf:<DLF weights file>
checkpoint: null
# a SceneSpec JSON (from `lfcc scenes` or by hand) or a preset name (conf/rollout/scenes/<name>.json)
scene: null
frames: null          # steps after frame 0; null: the scene's duration
export: []            # any of npz, ply, vtk
npz_layout: run       # run: one rollout.npz (particles by id); frame: one file per frame
render: false         # PNG frames and an animated GIF
render_every: 1
gif_fps: 25.0
domain_box: null      # [[x, y, z], [x, y, z]]: particles outside are removed (and counted)
max_speed: null       # clamps, off by default
max_correction: null
boundary_guard: false # true: particles that cross a wall (or enter an obstacle) are put back inside, counted
suite: null           # +suite=stability
