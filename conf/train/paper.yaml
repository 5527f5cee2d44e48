# The paper's recipe, the defaults of pipeline.config TrainConfig (the reference's, reference-notes §4): 50,000
# iterations at batch 16, weeks on 2 cores (docs/training.md); +experiment=paper uses it, on a GPU.
# This preset changes no key (tests/config/test_config.py).
