"""Scene effects -> SPlisHSPlasH material settings: only what the scene calls for.

Every effect the spec leaves out gets method 0 (off: it costs nothing, NOTES §7).
SPlisHSPlasH silently ignores unknown keys and invalid method ids, so the material
block is built only from the tables below and checked against them again.
"""
from __future__ import annotations

from typing import Any

# effect -> (method key, {method name: solver id}, {our parameter: solver key})
EFFECTS: dict[str, tuple[str, dict[str, int], dict[str, str]]] = {
    "viscosity": ("viscosityMethod",
                  {"standard": 1, "bender_koschier_2017": 2, "peer_2015": 3, "peer_2016": 4, "takahashi_2015": 5,
                   "weiler_2018": 6},
                  {"coefficient": "viscosity", "boundary_coefficient": "viscosityBoundary"}),
    "surface_tension": ("surfaceTensionMethod",
                        {"becker_2007": 1, "akinci_2013": 2, "he_2014": 3, "jeske_2023": 4, "zorilla_2020": 5},
                        {"coefficient": "surfaceTension"}),
    "vorticity": ("vorticityMethod", {"micropolar_bender_2017": 1, "vorticity_confinement": 2, "liu_2021": 3},
                  {"coefficient": "vorticity"}),
    "drag": ("dragMethod", {"macklin_2014": 1, "gissler_2017": 2}, {"coefficient": "drag"}),
}
MATERIAL_KEYS = {"id", "density0", "maxEmitterParticles", "elasticityMethod"} | {
    k for method_key, _, params in EFFECTS.values() for k in (method_key, *params.values())}


def material(effects: dict[str, dict[str, Any] | None], density: float) -> dict[str, Any]:
    m: dict[str, Any] = {"id": "Fluid", "density0": float(density), "maxEmitterParticles": 0, "elasticityMethod": 0}
    for name, (method_key, methods, params) in EFFECTS.items():
        chosen = effects.get(name)
        if chosen is None:
            m[method_key] = 0
            continue
        m[method_key] = methods[chosen["method"]]
        for ours, theirs in params.items():
            if ours in chosen:
                m[theirs] = float(chosen[ours])
    check_material(m)
    return m


def check_material(m: dict[str, Any]) -> None:
    unknown = set(m) - MATERIAL_KEYS
    if unknown:
        raise ValueError(f"material keys SPlisHSPlasH would ignore: {', '.join(sorted(unknown))}")
    for name, (method_key, methods, _) in EFFECTS.items():
        if m.get(method_key, 0) not in (0, *methods.values()):
            raise ValueError(f"{method_key}={m[method_key]} is not a valid {name} method id "
                             f"(valid: 0 = off, {sorted(methods.values())})")


def expected_methods(effects: dict[str, dict[str, Any] | None]) -> dict[str, int]:
    """Method id the solver must report for each effect after set-up."""
    return {name: (0 if effects.get(name) is None else methods[effects[name]["method"]])
            for name, (_, methods, _) in EFFECTS.items()}
