checkpoint: null
split: test
init_stride: 5
horizons: [1, 5, 10, 20, 50, 100]
restart_horizons: []  # also roll on from the Table 1 starts and report the error at f+h (the sweep: [5, 10, 20])
sequence_end_frames: 10
timing_repeats: 5
max_scenes: null
