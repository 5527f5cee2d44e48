"""Scene effects -> SPlisHSPlasH material settings: only what the scene calls for.

Every effect the spec leaves out gets method 0 (off: it costs nothing, reference-notes §7).
SPlisHSPlasH 2.19 silently ignores unknown keys and invalid method ids, and reads a
method's parameters only from a block named after the method (a flat "viscosity": 0.3
is ignored and the default 0.01 runs), so the material is built only from the tables
below, checked against them again, and the worker reads every value back after set-up.
"""
from __future__ import annotations

from typing import Any

# effect -> (method key, {method name: (solver id, the solver's name of the method = its parameter block)},
#            {our parameter: solver key})
EFFECTS: dict[str, tuple[str, dict[str, tuple[int, str]], dict[str, str]]] = {
    "viscosity": ("viscosityMethod",
                  {"standard": (1, "Standard viscosity"), "bender_koschier_2017": (2, "Bender and Koschier 2017"),
                   "peer_2015": (3, "Peer et al. 2015"), "peer_2016": (4, "Peer et al. 2016"),
                   "takahashi_2015": (5, "Takahashi et al. 2015 (improved)"),
                   "weiler_2018": (6, "Weiler et al. 2018")},
                  {"coefficient": "viscosity", "boundary_coefficient": "viscosityBoundary",
                   "max_iterations": "viscoMaxIter", "max_error": "viscoMaxError"}),
    "surface_tension": ("surfaceTensionMethod",
                        {"becker_2007": (1, "Becker & Teschner 2007"), "akinci_2013": (2, "Akinci et al. 2013"),
                         "he_2014": (3, "He et al. 2014"), "jeske_2023": (4, "Jeske et al. 2023"),
                         "zorilla_2020": (5, "Zorilla, Ritter, et al. 2020")},
                        {"coefficient": "surfaceTension"}),
    "vorticity": ("vorticityMethod",
                  {"micropolar_bender_2017": (1, "Bender et al. 2017"),
                   "vorticity_confinement": (2, "Vorticity confinement"), "liu_2021": (3, "Liu et al. 2021")},
                  {"coefficient": "vorticity"}),
    "drag": ("dragMethod", {"macklin_2014": (1, "Macklin et al. 2014"), "gissler_2017": (2, "Gissler et al. 2017")},
             {"coefficient": "drag"}),
}
MATERIAL_KEYS = {"id", "density0", "maxEmitterParticles", "elasticityMethod"} | {
    key for method_key, methods, _ in EFFECTS.values() for key in (method_key, *(b for _, b in methods.values()))}


def material(effects: dict[str, dict[str, Any] | None], density: float) -> dict[str, Any]:
    m: dict[str, Any] = {"id": "Fluid", "density0": float(density), "maxEmitterParticles": 0, "elasticityMethod": 0}
    for name, (method_key, methods, _) in EFFECTS.items():
        chosen = effects.get(name)
        if chosen is None:
            m[method_key] = 0
            continue
        method_id, block = methods[chosen["method"]]
        m[method_key] = method_id
        m[block] = parameters(name, chosen)
    check_material(m)
    return m


def parameters(effect: str, chosen: dict[str, Any]) -> dict[str, float]:
    """The solver's parameter block of one chosen effect ({solver key: value})."""
    params = EFFECTS[effect][2]
    return {params[k]: float(v) for k, v in chosen.items() if k in params and v is not None}


def check_material(m: dict[str, Any]) -> None:
    unknown = set(m) - MATERIAL_KEYS
    if unknown:
        raise ValueError(f"material keys SPlisHSPlasH would ignore: {', '.join(sorted(unknown))}")
    for name, (method_key, methods, params) in EFFECTS.items():
        ids = {method_id: block for method_id, block in methods.values()}
        if m.get(method_key, 0) not in (0, *ids):
            raise ValueError(f"{method_key}={m[method_key]} is not a valid {name} method id "
                             f"(valid: 0 = off, {sorted(ids)})")
        for method_id, block in ids.items():
            if block in m and method_id != m[method_key]:
                raise ValueError(f"material block {block!r} is ignored: {method_key} is {m[method_key]}")
            bad = set(m.get(block, {})) - set(params.values())
            if bad:
                raise ValueError(f"keys in {block!r} SPlisHSPlasH would ignore: {', '.join(sorted(bad))}")


def expected_methods(effects: dict[str, dict[str, Any] | None]) -> dict[str, int]:
    """Method id the solver must report for each effect after set-up."""
    return {name: (0 if effects.get(name) is None else methods[effects[name]["method"]][0])
            for name, (_, methods, _) in EFFECTS.items()}


def expected_parameters(effects: dict[str, dict[str, Any] | None]) -> dict[str, dict[str, float]]:
    """{effect: {solver key: value}} the solver must report after set-up, for the effects that are on."""
    return {name: parameters(name, chosen) for name, chosen in effects.items() if chosen is not None}
