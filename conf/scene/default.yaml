# The defaults: pipeline.config SceneConfig (the distribution scenes are sampled from (reference-notes §5); effects absent (null) are off).
# Presets beside this file change some of them; this one changes none (tests/config/test_config.py).
