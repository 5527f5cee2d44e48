# The defaults: pipeline.config PathsConfig (one root for every artifact; LFCC_ROOT overrides the default ./lfcc-out).
# Presets beside this file change some of them; this one changes none (tests/config/test_config.py).
