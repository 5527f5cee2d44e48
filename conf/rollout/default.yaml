# The defaults: pipeline.config RolloutConfig (the learned simulator on one scene; +suite=stability for the suite).
# Presets beside this file change some of them; this one changes none (tests/config/test_config.py).
