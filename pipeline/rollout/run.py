"""The learned simulator on one scene spec: what `lfcc rollout` and the stability suite both run.

A scene is a SceneSpec JSON or a preset name (conf/rollout/scenes/); `roll` steps it, measures every
frame, and exports and renders it where asked. The guards (rollout.max_speed, max_correction,
boundary_guard) are one Guards value, and sub-stepping (rollout.substep_fraction, max_substeps) one
Substeps value or None, each built from the rollout config in one place.
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from pipeline.errors import NonFiniteState, UserInputError
from pipeline.paths import CONF_DIR
from pipeline.rollout.export import Exporter
from pipeline.rollout.measure import Measures, summarize
from pipeline.rollout.render import Film, Renderer, view_bounds
from pipeline.rollout.simulate import Frame, Guards, Rollout, Substeps
from pipeline.rollout.viewer import Viewer
from pipeline.rollout.writer import Writer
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


def substeps(rcfg) -> Substeps | None:
    return None if rcfg.substep_fraction is None else Substeps(rcfg.substep_fraction, rcfg.max_substeps)


def guard_settings(rcfg) -> dict:
    """The guards as the records of a run state them."""
    return asdict(guards(rcfg))


def substep_settings(rcfg) -> dict | None:
    """The sub-stepping as the records of a run state it (None: off)."""
    split = substeps(rcfg)
    return None if split is None else asdict(split)


def roll(net, spec: SceneSpec, device, rcfg, steps: int, out: Path | None = None, title: str = "",
         keep: bool = False, density_every: int = 1) -> Result:
    """Roll out `steps` frames; a non-finite state ends it early and is returned, not raised. Exports and
    pictures are written by a Writer beside the simulation, every rcfg.render_every-th frame drawn."""
    sim = Rollout(net, spec, device, guards(rcfg), rcfg.domain_box, rcfg.viscosity, substeps(rcfg))
    measures = Measures(sim.domain, spec.particle_radius, density_every)
    exporter = Exporter(out, list(rcfg.export), rcfg.npz_layout) if out is not None and rcfg.export else None
    film = (Film(Renderer(sim.domain.meshes(), view_bounds(spec), spec.particle_radius, title), out, rcfg.gif_fps)
            if out is not None and rcfg.render else None)
    viewer = (Viewer(out / "viewer.html", title, sim.domain.meshes(), view_bounds(spec), spec.particle_radius,
                     spec.fps, "learned") if out is not None and rcfg.viewer else None)
    kept, files, error = [], [], None
    start = time.perf_counter()
    with Writer() as writer, tqdm(total=steps + 1, desc=spec.scene_id, unit="frame", leave=False) as bar:
        try:
            for f in sim.frames(steps):
                measures.add(f)
                drawn = film if film and f.index % rcfg.render_every == 0 else None
                if exporter or drawn or viewer:
                    writer.submit(_write, own_copy(f), exporter, drawn, viewer)
                if keep:
                    kept.append((f.ids, f.pos, f.vel))
                bar.update(1)
        except NonFiniteState as err:
            error = err
        for part in (exporter, film, viewer):
            if part:
                writer.submit(lambda p: files.extend(p.close()), part)
        writer.close()
    return Result(measures.rows, summarize(measures.rows, error), error, kept, files, time.perf_counter() - start)


def own_copy(f: Frame) -> Frame:
    """The frame with arrays of its own: the writer reads them while the simulation goes on, whose numpy
    arrays may be views of its tensors."""
    return replace(f, pos=f.pos.copy(), vel=f.vel.copy(), ids=f.ids.copy())


def _write(f: Frame, *parts) -> None:
    for part in parts:
        if part:
            part.add(f)
