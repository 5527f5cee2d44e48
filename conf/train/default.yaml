# The defaults: pipeline/config.py TrainConfig (the reference recipe (NOTES §4)).
# Presets beside this file change some of them; this one changes none (tests/test_config.py).
