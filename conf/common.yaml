# @package _global_
# Shared by every stage: run folders under the output root, never in the cwd.
defaults:
  - paths: default
  - tracking: default

hydra:
  run:
    dir: ${paths.runs}/${hydra.job.name}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: ${paths.runs}/${hydra.job.name}-multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
  help:
    app_name: lfcc
