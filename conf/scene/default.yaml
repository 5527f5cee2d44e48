# The defaults: pipeline/config.py SceneConfig (the distribution scenes are sampled from (NOTES §5); effects absent (null) are off).
# Presets beside this file change some of them; this one changes none (tests/test_config.py).
