# @package _global_
# A minutes-long check that the accuracy-cost sweep works end to end (`+sweep=smoke`):
# one tiny learned model, two DFSPH settings, a reference that is only moderately tight,
# restarts from every 4th frame to n+2 and n+4, and a two-size scaling run.
# Add a point: +report.sweep.learned.<label>=[overrides]; drop one: ~report.sweep.learned.<label>.
report:
  sweep:
    name: smoke
    train_overrides: [train.iterations=2, train.batch_size=1, train.shuffle_buffer=4]
    learned:
      tiny: ["model.channels=[8,8,8,3]"]
    solver:
      dataset: {}
      loose: {max_error: 2.0, max_error_v: 2.0}
    reference: {time_step: fixed, dt: 0.002, max_error: 0.01}
    max_scenes: 1
    init_stride: 4
    horizons: [4]
    repeats: 2
    effects: true
    scaling: {particles: [300, 1200], frames: 3, repeats: 1}
