# The paper's network (NOTES §1): pipeline/config.py ModelConfig's defaults, unchanged (tests/test_config.py).
