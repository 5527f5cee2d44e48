# @package _global_
# A quick run of the stability suite (`+suite=smoke`): a few scenes, 40 frames each, the same thresholds.
defaults:
  - stability
  - _self_

rollout:
  suite:
    name: smoke
    scenes: [floor_impact_10, rest_in_box, particle_pair, emitter_obstacle, drop_box, drop_box_offset_1000]
    at_rest: [rest_in_box]
    max_frames: 40
