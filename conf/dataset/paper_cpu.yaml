# @package _global_
# The paper's regime (its sampler, material and solver: dataset=paper) at a CPU budget: small bodies
# (the low end of the paper's scale range) and 2-s scenes, the splashing part that the paper's 16-s
# scenes spend most of their frames after (docs/training.md). The data the shipped model trains on:
# about 30 min on 2 cores.
defaults:
  - paper
  - _self_

dataset:
  name: paper_cpu
  num_train: 48
  num_valid: 2
  num_test: 4
  duration: 2.0
scene:
  scale: [0.5, 0.7]
