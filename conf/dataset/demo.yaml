# A handful of short, small scenes (about a minute on 2 cores): make demo and the tests.
defaults:
  - default
  - _self_

name: demo
num_train: 4
num_valid: 1
num_test: 1
duration: 1.0
