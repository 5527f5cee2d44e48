"""What each solver effect costs, measured (`lfcc bench bench.target=groundtruth`, the accuracy-cost sweep).

One scene is run with no effects, then with each effect method alone, serially and single-threaded.
Reported: wall seconds of time stepping per simulated second (the boundary map set-up excluded) and
the ratio to the run with no effects.
"""
from __future__ import annotations

import json
from pathlib import Path

from tqdm import tqdm

from pipeline import tables
from pipeline.groundtruth.jobs import run_worker
from pipeline.scenes.spec import SceneSpec

VARIANTS = [
    ("none", None, None),
    ("viscosity", "standard", {"coefficient": 0.01}),
    ("viscosity", "weiler_2018", {"coefficient": 0.01}),
    ("viscosity", "bender_koschier_2017", {"coefficient": 0.01}),
    ("surface_tension", "akinci_2013", {"coefficient": 0.05}),
    ("surface_tension", "becker_2007", {"coefficient": 0.05}),
    ("vorticity", "vorticity_confinement", {"coefficient": 0.01}),
    ("drag", "macklin_2014", {"coefficient": 0.01}),
]


def effect_costs(base: SceneSpec, solver: dict, out: Path) -> list[dict]:
    """The scene `base` with no effects, then with each effect method alone (solver single-threaded)."""
    solver = {**solver, "threads": 1}
    rows = []
    for effect, method, params in tqdm(VARIANTS, desc="effects", unit="run"):
        spec = SceneSpec.from_dict(json.loads(base.to_json()))
        spec.effects = {k: None for k in ("viscosity", "surface_tension", "vorticity", "drag")}
        if method:
            spec.effects[effect] = {"method": method, **params}
        name = f"{effect}-{method or 'off'}"
        job = out / "jobs" / name
        job.mkdir(parents=True, exist_ok=True)
        bar = tqdm(total=spec.num_frames, desc=name, unit="frame", leave=False)
        result = run_worker(job, spec, solver, name, solver["timeout_s"], bar)
        bar.close()
        rows.append({"effect": effect, "method": method or "-", "status": result["status"],
                     "particles": result.get("particles"), "wall_s_per_sim_s": result.get("wall_s_per_sim_s")})
    ref = rows[0]["wall_s_per_sim_s"]
    for r in rows:
        r["ratio_to_none"] = r["wall_s_per_sim_s"] / ref if r["wall_s_per_sim_s"] and ref else None
    return rows


def markdown(rows: list[dict]) -> str:
    return tables.markdown(["effect", "method", "particles", "wall s per simulated s", "ratio to no effects"],
                           [[r["effect"], r["method"], r["particles"], r["wall_s_per_sim_s"] or r["status"],
                             r["ratio_to_none"]] for r in rows])
