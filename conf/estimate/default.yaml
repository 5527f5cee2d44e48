# The defaults: pipeline.config EstimateConfig (viscosity by backpropagation; docs/estimate.md).
# Presets beside this file change some of them; this one changes none (tests/config/test_config.py).
