# The defaults: pipeline.config SolverConfig (DFSPH: CFL time step up to 5 ms (reference-notes §9 gives its restart error, 1.65 / 4.55 mm
# against 0.60 / 1.65 mm for fixed 1 ms; cheaper where the fluid is calm)).
# Presets beside this file change some of them; this one changes none (tests/config/test_config.py).
