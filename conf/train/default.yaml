# The reference recipe (NOTES §4).
iterations: 50000
batch_size: 16
lr: 0.001
adam_eps: 1.0e-06
lr_schedule: reference
loss_gamma: 0.5
neighbor_scale: 40.0
naive_loss: false
position_gradients: true
checkpoint_every: 1000
validate_every: 1000
shuffle_buffer: 512
num_workers: 0
seed: 0
device: cpu
# a rerun that finds last.pt: auto (resume; refuse if keys other than iterations, checkpoint_every,
# validate_every, device, num_workers, tracking.*, paths.* changed), changed (resume with the new values),
# never (move the old files to previous-<time>/ and start afresh)
resume: auto
