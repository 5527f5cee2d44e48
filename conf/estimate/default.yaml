# null: the checkpoint this config's training wrote; or a path, runs:/<mlflow run id>
checkpoint: null
split: test
scenes: null               # scene ids; null: every scene of the split (dataset=viscosity_small: the 5 sweep scenes)
starts: 10                 # random initial values per scene, as the paper's Table 3; 0: the loss surface only
seed: 0
bounds: [0.0, 0.5]         # nu = low + (high - low) sigmoid(theta): never outside
init_range: [0.01, 0.3]    # initial values, uniform: the training data's range
window: 3                  # learned steps per window compared with ground truth (docs/estimate.md: why 3)
start_frames: [0, 10, 20]  # the motion early on, where viscosity shapes it
iterations: 10             # L-BFGS iterations (strong-Wolfe line search) on theta
lr: 1.0
gradients: [positions, features]  # positions: through the geometry too; features: inputs only (the reference's op)
surface_points: 11         # the loss on a grid of nu over bounds, per scene and mode (0: none)
device: cpu
