# The defaults: pipeline.config DatasetConfig (make data: a modest default (tens of scenes, a few simulated seconds each)).
# Presets beside this file change some of them; this one changes none (tests/config/test_config.py).
