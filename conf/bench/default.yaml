# The defaults: pipeline.config BenchConfig (Side-by-side timings).
# Presets beside this file change some of them; this one changes none (tests/config/test_config.py).
