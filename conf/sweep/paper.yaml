# @package _global_
# What accuracy costs in the paper's regime: `lfcc data dataset=paper_sweep && LFCC_DLF_WEIGHTS=/path/to/
# dlf_pretrained_model_weights.pt lfcc report +sweep=paper` (without the file the published point fails, named).
# Test scenes of 3-10k fluid particles from the paper's sampler, simulated as its data (solver=dlf2020:
# fixed 1 ms, Akinci 2012 walls, Bender-Koschier viscosity), against a fixed 0.5 ms reference;
# restarts from every 5th frame. Learned points: the published weights (50,000 iterations), and any
# trained here (+report.sweep.learned.<label>=[...] with report.sweep.train_overrides and training scenes).
defaults:
  - override /dataset: paper_sweep

report:
  sweep:
    name: paper
    train_overrides: []
    learned:
      published: ["eval.checkpoint=dlf:${oc.env:LFCC_DLF_WEIGHTS,dlf_pretrained_model_weights.pt}"]
    solver:
      dataset: {}
      fixed_2ms: {dt: 0.002}
      fixed_4ms: {dt: 0.004}
      cfl_5ms: {time_step: cfl, cfl_max_dt: 0.005}
    reference: {time_step: fixed, dt: 0.0005, max_error: 0.01, max_error_v: 0.1}
    max_scenes: 3
    particles: [3000, 10000]
    init_stride: 5
    horizons: [5, 10, 20]
    repeats: 2
    effects: false
    scaling: {particles: [1000, 4000, 16000, 32000], frames: 6, repeats: 2}
