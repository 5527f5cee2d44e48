# As the reference (DLF) data: fixed 1 ms step, maxError 0.01 %, maxErrorV 0.1 %.
defaults:
  - default
  - _self_

time_step: fixed
dt: 0.001
max_error: 0.01
max_error_v: 0.1
