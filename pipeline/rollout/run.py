"""The learned simulator on one scene spec: what `lfcc rollout` and the stability suite both run.

A scene is a SceneSpec JSON or a preset name (conf/rollout/scenes/); `roll` steps it, measures every
frame, and exports and renders it where asked. The guards (rollout.max_speed, max_correction,
boundary_guard) are one Guards value, built from the rollout config in one place.
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from pipeline.errors import NonFiniteState, UserInputError
from pipeline.paths import CONF_DIR
from pipeline.rollout.export import Exporter
from pipeline.rollout.measure import Measures, speed_bound, summarize
from pipeline.rollout.render import Renderer, gif, view_bounds
from pipeline.rollout.simulate import Guards, Rollout
from pipeline.scenes.spec import SceneSpec, validate

PRESETS = CONF_DIR / "rollout" / "scenes"


def scene_file(ref: str | None) -> Path:
    """A SceneSpec path, or a preset's: rollout.scene=<name> reads conf/rollout/scenes/<name>.json."""
    presets = sorted(p.stem for p in PRESETS.glob("*.json"))
    if ref is None:
        raise UserInputError(f"no scene: set rollout.scene to a SceneSpec JSON or a preset ({', '.join(presets)})")
    path = Path(ref).expanduser()
    if path.is_file():
        return path
    if (PRESETS / f"{ref}.json").is_file():
        return PRESETS / f"{ref}.json"
    raise UserInputError(f"rollout.scene={ref}: neither a file nor a preset; presets: {', '.join(presets)}")


def load_scene(ref: str | None, scene_cfg=None) -> SceneSpec:
    """The validated spec; its particles (emitted ones included) and boundary samples bounded by scene_cfg's
    max_particles and max_boundary_particles where given, else by validate's defaults."""
    spec = SceneSpec.load(scene_file(ref))
    limits = {} if scene_cfg is None else {"max_particles": scene_cfg.max_particles,
                                           "max_boundary_particles": scene_cfg.max_boundary_particles}
    validate(spec, **limits)
    return spec


@dataclass
class Result:
    rows: list[dict]
    summary: dict
    error: NonFiniteState | None
    frames: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = field(default_factory=list)  # (ids, pos, vel), kept
    files: list[Path] = field(default_factory=list)
    wall_s: float = 0.0


def guards(rcfg) -> Guards:
    return Guards(rcfg.max_speed, rcfg.max_correction, rcfg.boundary_guard)


def guard_settings(rcfg) -> dict:
    """The guards as the records of a run state them."""
    return asdict(guards(rcfg))


def roll(net, spec: SceneSpec, device, rcfg, steps: int, out: Path | None = None, title: str = "",
         keep: bool = False, density_every: int = 1) -> Result:
    """Roll out `steps` frames; a non-finite state ends it early and is returned, not raised."""
    sim = Rollout(net, spec, device, guards(rcfg), rcfg.domain_box, rcfg.viscosity)
    measures = Measures(sim.domain, spec.particle_radius, density_every)
    exporter = Exporter(out, list(rcfg.export), rcfg.npz_layout) if out is not None and rcfg.export else None
    renderer = (Renderer(sim.domain.meshes(), view_bounds(spec), speed_bound(spec), title)
                if out is not None and rcfg.render else None)
    pngs, kept, error = [], [], None
    start = time.perf_counter()
    with tqdm(total=steps + 1, desc=spec.scene_id, unit="frame", leave=False) as bar:
        try:
            for f in sim.frames(steps):
                measures.add(f)
                if exporter:
                    exporter.add(f)
                if renderer and f.index % rcfg.render_every == 0:
                    pngs.append(renderer.png(out / "png" / f"frame_{f.index:05d}.png", f.pos, f.vel,
                                             f"frame {f.index}, t = {f.time:.2f} s, {len(f.ids)} particles"))
                if keep:
                    kept.append((f.ids, f.pos, f.vel))
                bar.update(1)
        except NonFiniteState as err:
            error = err
    files = exporter.close() if exporter else []
    if pngs:
        files.append(gif(pngs, out / "rollout.gif", rcfg.gif_fps))
    return Result(measures.rows, summarize(measures.rows, error), error, kept, files, time.perf_counter() - start)
