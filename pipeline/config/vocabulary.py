"""The names config values may take. The schema owns them, so it imports no stage: the modules that
implement them (scenes.containers, scenes.shapes, groundtruth.splishsplash, groundtruth.effects, which map
each name to geometry or a solver id) implement exactly these (tests/config/test_config.py)."""
from __future__ import annotations

CONTAINERS = ("box", "box_small", "slanted_x", "slanted_diagonal", "curved_valley", "bowl", "bumpy", "waves",
              "ramp_step", "cylinder")
SHAPES = ("cube", "sphere", "torus", "cone", "cylinder")
BOUNDARY_METHODS = ("akinci_2012", "koschier_2017", "bender_2019", "nogina_sellan_2026")
EFFECT_METHODS = {
    "viscosity": ("standard", "bender_koschier_2017", "peer_2015", "peer_2016", "takahashi_2015", "weiler_2018"),
    "surface_tension": ("becker_2007", "akinci_2013", "he_2014", "jeske_2023", "zorilla_2020"),
    "vorticity": ("micropolar_bender_2017", "vorticity_confinement", "liu_2021"),
    "drag": ("macklin_2014", "gissler_2017"),
}
