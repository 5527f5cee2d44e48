# @package _global_
# Table 2 "w/ naive loss": gamma = 1 and phi_i = 1 in eq. 16.
train:
  naive_loss: true
  loss_gamma: 1.0
tracking:
  run_name: ablation_naive_loss
