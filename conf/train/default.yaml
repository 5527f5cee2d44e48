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
