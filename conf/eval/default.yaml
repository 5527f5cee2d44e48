# The defaults: pipeline.config EvalConfig (the paper's protocol (Tables 1 and 2) and rollouts from frame 0).
# Presets beside this file change some of them; this one changes none (tests/config/test_config.py).
