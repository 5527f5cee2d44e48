# The paper's network (reference-notes §1): pipeline.config ModelConfig's defaults, unchanged (tests/config/test_config.py).
