# @package _global_
# The hard-case stability suite (`lfcc rollout +suite=stability`, docs/stability.md): every scene on the
# learned model (rollout.checkpoint) and on the DFSPH ground truth (this config's solver settings).
# Scenes are presets in conf/rollout/scenes/ (SceneSpec JSON a user can open, run alone with
# `lfcc rollout rollout.scene=<name>`); a threshold's reason says why it is where it is.
rollout:
  suite:
    name: stability
    scenes: [floor_impact_10, floor_impact_20, head_on_three, thin_sheet, rest_in_box, single_particle,
             particle_pair, dense_wall, dense_corner, ramp_step_high, slanted_diagonal_high, emitter_fill,
             default_1000, on_boundary, drop_box, drop_box_offset_1000, obj_container, emitter_obstacle]
    at_rest: [rest_in_box]
    # [moved scene, its twin at the origin] pairs: measured (float32 far from the origin), not judged
    twins: [[drop_box_offset_1000, drop_box]]
    simulators: [learned, groundtruth]
    max_frames: null
    density_every: 5
    thresholds:
      left_total:
        value: 0.01
        reason: "DFSPH loses no fluid through the walls; 1 % gone is a leak a user sees (the published weights lose 4.9 % by frame 40 of a box impact)"
      leaving_frame:
        value: 0.01
        reason: "the same limit at any single frame: a splash through a wall that comes back is still a leak"
      speed_factor:
        value: 4.0
        reason: "no particle gets faster than its start speed plus a fall through the container without an energy source, but SPH splashes throw single particles at up to 3.4x that (DFSPH, obj_container); 4x is a blow-up"
      energy_growth:
        value: 0.05
        reason: "kinetic plus potential energy per unit mass can only fall without a source (emitter scenes are exempt); 5 % above the start is energy made by the simulator"
      compression_mean:
        value: 0.05
        reason: "the SPH estimate from the fluid alone stays near 1 % on the DFSPH runs (max_error 0.05 %); 5 % mean compression is visible volume loss"
      rest_drift_mm:
        value: 12.5
        reason: "fluid at rest must stay put: half a particle radius of mean drift is settling, more is a flow the model invents"
      rest_speed:
        value: 0.25
        reason: "fluid at rest: no particle faster than 0.25 m/s (settling from the lattice start is slower)"
