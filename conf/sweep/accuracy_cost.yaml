# @package _global_
# What accuracy costs in time: `lfcc report +sweep=accuracy_cost [dataset=demo]`.
# Every learned model is trained (train_overrides, then its own overrides; or named by
# eval.checkpoint=..., e.g. dlf:WEIGHTS) and evaluated; every DFSPH setting is restarted from
# one tight reference run of the same scenes. Error = the restart errors n+1, n+2, n+h from
# every init_stride-th reference frame (mean, std, 10-90 %); cost = wall time per 50 Hz frame.
report:
  sweep:
    name: accuracy_cost
    train_overrides: [train=demo]
    learned:
      default: [+experiment=default]
      ablation_no_window: [+experiment=ablation_no_window]
      ablation_no_interpolation: [+experiment=ablation_no_interpolation]
      pcnn: [+experiment=pcnn]
      narrow: ["model.channels=[16,32,32,3]"]
      wide: ["model.channels=[48,96,96,3]"]
      kernel_3: ["model.kernel_size=[3,3,3]"]
      kernel_5: ["model.kernel_size=[5,5,5]"]
      radius_small: [model.radius_scale=1.2]
      radius_large: [model.radius_scale=2.0]
    solver:
      dataset: {}
      cfl_5ms_err_0.5pct: {max_error: 0.5, max_error_v: 0.5}
      cfl_5ms_err_2pct: {max_error: 2.0, max_error_v: 2.0}
      cfl_2ms: {cfl_max_dt: 0.002}
      cfl_10ms: {cfl_max_dt: 0.01}
      fixed_1ms: {time_step: fixed, dt: 0.001}
      fixed_2ms: {time_step: fixed, dt: 0.002}
    reference: {time_step: fixed, dt: 0.0005, max_error: 0.01, max_error_v: 0.01}
    max_scenes: 1
    init_stride: 5
    horizons: [5, 10, 20]
    repeats: 3
    effects: true
