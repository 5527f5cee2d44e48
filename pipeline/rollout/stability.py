"""`lfcc rollout +suite=stability`: named hard cases on the learned model and on the DFSPH ground truth.

Each scene (a SceneSpec preset) runs on both simulators and is measured the same way
(pipeline.rollout.measure); the suite's thresholds, each with its reason, turn the
figures into pass or fail. The ground truth is one worker process per scene with the
data set's solver settings (`lfcc groundtruth`'s worker, reused when a finished run
has the same spec and settings); a scene the solver cannot take (emitters, obstacles,
fewer than 8 particles) is marked learned-only, never dropped. Results: a table
(Markdown, JSON) under <paths.rollouts>/<model>/<suite>/, printed and in MLflow, and one
picture per failing case at the frame it failed, its culprits in red.
"""
from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import numpy as np
from omegaconf import OmegaConf
from tqdm import tqdm

from pipeline import tables, tracking
from pipeline.timing import machine
from pipeline.errors import StageFailed, UserInputError
from pipeline.groundtruth.worker import unsupported
from pipeline.locks import output_folder
from pipeline.paths import Paths, atomic_write_text
from pipeline.groundtruth.jobs import simulate
from pipeline.rollout.measure import MM, Measures, speed_bound, summarize
from pipeline.rollout import viewer
from pipeline.rollout.render import Renderer, speed_scale, view_bounds
from pipeline.rollout.simulate import Frame, name_ids
from pipeline.rollout.run import guard_settings, load_scene, roll, substep_settings
from pipeline.scenes.spec import SceneSpec

HEADERS = ["scene", "simulator", "result", "frames", "particles", "first non-finite", "left (total %)",
           "out (max %, frame)", "max speed m/s (frame)", "energy growth %", "compression mean / max %",
           "drift mm", "guarded (total, max/frame)", "ms/frame", "why"]
TWIN_HEADERS = ["scene", "twin", "simulator", "particles compared", "frame 0 max mm", "first frame over 1 mm",
                "max mm (frame)", "mean mm at the last frame"]
TWIN_MM = 1.0  # a difference a user would see: 4 % of a particle radius


def _ids_up_to(rows: list[dict], frame: int) -> list[int]:
    return [i for r in rows[:frame + 1] for i in r["newly_left"]]


def check(s: dict, rows: list[dict], thresholds: dict, at_rest: bool, bound: float,
          emitters: bool) -> list[dict]:
    """The failed checks of one run: each with its frame, the particles involved and a message."""
    failures = []

    def fail(check_name: str, frame: int, particles: list[int], text: str) -> None:
        who = f"; particles {name_ids(particles)}" if particles else ""
        failures.append({"check": check_name, "frame": int(frame), "particles": [int(p) for p in particles[:10]],
                         "message": f"{text} at frame {frame}{who}"})

    def limit(key: str) -> float | None:
        return thresholds[key]["value"] if key in thresholds else None

    if s["first_nonfinite"]:
        fail("nonfinite", s["first_nonfinite"]["frame"], s["first_nonfinite"]["particles"], "non-finite state")
    if (v := limit("left_total")) is not None and s["left_total"] > v:
        frame = next(r["frame"] for r in rows if r["left_total"] > v)
        fail("left_total", frame, _ids_up_to(rows, frame),
             f"{100 * s['left_total']:.2f} % of the particles left the domain (limit {100 * v:.2f} %), past the limit")
    if (v := limit("leaving_frame")) is not None and s["leaving_frame"]["value"] > v:
        frame = s["leaving_frame"]["frame"]
        fail("leaving_frame", frame, _ids_up_to(rows, frame),
             f"{100 * s['leaving_frame']['value']:.2f} % of the particles out of the domain (limit {100 * v:.2f} %)")
    if (v := limit("speed_factor")) is not None and s["max_speed"]["value"] > v * bound:
        fail("speed_factor", s["max_speed"]["frame"], [s["max_speed"]["particle"]],
             f"speed {s['max_speed']['value']:.2f} m/s > {v} x {bound:.2f} m/s (start speed plus a fall through "
             f"the container)")
    if (v := limit("energy_growth")) is not None and not emitters and s["energy_growth"]["value"] > v:
        frame = s["energy_growth"]["frame"]
        fail("energy_growth", frame, [rows[frame]["fastest"]],
             f"mechanical energy grew {100 * s['energy_growth']['value']:.1f} % with no source (limit {100 * v:.1f} %)")
    if (v := limit("compression_mean")) is not None and s["compression_mean"] and s["compression_mean"]["value"] > v:
        frame = s["compression_mean"]["frame"]
        fail("compression_mean", frame, [rows[frame]["densest"]],
             f"mean compression {100 * s['compression_mean']['value']:.1f} % (limit {100 * v:.1f} %)")
    if at_rest and (v := limit("rest_drift_mm")) is not None and s["drift_mm"]["value"] > v:
        fail("rest_drift_mm", s["drift_mm"]["frame"], [s["drift_mm"]["particle"]],
             f"fluid at rest drifted {s['drift_mm']['value']:.1f} mm on average (limit {v} mm)")
    if at_rest and (v := limit("rest_speed")) is not None and s["max_speed"]["value"] > v:
        fail("rest_speed", s["max_speed"]["frame"], [s["max_speed"]["particle"]],
             f"fluid at rest reached {s['max_speed']['value']:.2f} m/s (limit {v} m/s)")
    return failures


def case_names(scenes: list[str]) -> dict[str, str]:
    """{scene reference: its case name}: a preset's name, or a SceneSpec file's stem."""
    names = {ref: Path(ref).stem for ref in scenes}
    twice = sorted({n for n in names.values() if list(names.values()).count(n) > 1})
    if twice:
        raise UserInputError(f"rollout.suite.scenes names {', '.join(twice)} more than once (cases are named by "
                             f"the file's stem)")
    return names


def _capped(spec: SceneSpec, max_frames: int | None) -> SceneSpec:
    if max_frames is None or spec.num_frames - 1 <= max_frames:
        return spec
    return dataclasses.replace(spec, duration=max_frames / spec.fps)


def learned_side(net, spec: SceneSpec, device, rcfg, density_every: int) -> tuple[dict, list[dict], callable]:
    """The learned rollout, every frame kept (a failing case is drawn at its frame; past a non-finite
    state, at the last finite one)."""
    result = roll(net, spec, device, rcfg, spec.num_frames - 1, keep=True, density_every=density_every)
    return ({**result.summary, "wall_s": result.wall_s}, result.rows,
            lambda k: result.frames[min(k, len(result.frames) - 1)])


def groundtruth_side(cfg, name: str, spec: SceneSpec, density_every: int) -> tuple[dict, list[dict], callable]:
    """The scene through the solver's worker (a finished run with the same spec and settings is reused)."""
    reason = unsupported(spec)
    if reason:
        return {"status": "n/a", "reason": f"learned only: the solver cannot take {reason}"}, [], None
    solver = OmegaConf.to_container(cfg.solver, resolve=True)
    job = Paths.from_config(cfg.paths).groundtruth / f"suite-{cfg.rollout.suite.name}" / name
    start = time.perf_counter()
    result = simulate(job, spec, solver)
    if result["status"] != "ok":
        return {"status": "fail", "reason": f"solver: {result['error']} (log: {result.get('log')})"}, [], None
    pos, vel = np.load(job / "positions.npy"), np.load(job / "velocities.npy")
    ids = np.arange(pos.shape[1])
    measures = Measures(spec.domain(), spec.particle_radius, density_every)
    for k in range(len(pos)):
        measures.add(Frame(k, k / spec.fps, pos[k], vel[k], ids, 0, ids[:0], 0.0))
    summary = summarize(measures.rows) | {"ms_per_frame": 1000 * result["stepping_s"] / max(1, result["frames"] - 2),
                                          "wall_s": time.perf_counter() - start, "solver_s": result["solver_s"]}
    return summary, measures.rows, lambda k: (ids, pos[k], vel[k])


def _row(name: str, simulator: str, c: dict) -> list:
    if c["status"] == "n/a" or "frames" not in c:
        return [name, simulator, c["status"], *[None] * (len(HEADERS) - 4), c["reason"]]

    def peak(d, scale=100.0):
        return "–" if not d else f"{d['value'] * scale:.2f} ({d['frame']})"

    nonfinite = c["first_nonfinite"]["frame"] if c["first_nonfinite"] else "none"
    comp = (f"{100 * c['compression_mean']['value']:.1f} / {100 * c['compression_max']['value']:.0f}"
            if c["compression_mean"] else "–")
    why = "; ".join(f["message"] for f in c["failures"])
    guarded = f"{c['guarded']['total']}, {c['guarded']['max']}" if c.get("boundary_guard") else "off"
    return [name, simulator, c["status"], c["frames"], f"{c['particles_start']}-{c['particles_max']}", nonfinite,
            f"{100 * c['left_total']:.2f}", peak(c["leaving_frame"]), peak(c["max_speed"], 1.0),
            f"{100 * c['energy_growth']['value']:.1f}" if not c.get("emitters") else "n/a (emitter)", comp,
            f"{c['drift_mm']['value']:.1f}", guarded, c["ms_per_frame"], why]


def twin_difference(offset, frame_of, twin_frame_of, frames: int) -> dict:
    """A moved scene's positions less its offset against its twin's, frame by frame (the particles both still
    have, by id): max and mean over particles (mm), in float64 from the stored float32."""
    per_frame = []
    for k in range(frames + 1):
        (ids, pos, _), (twin_ids, twin_pos, _) = frame_of(k), twin_frame_of(k)
        common, i, j = np.intersect1d(ids, twin_ids, return_indices=True)
        d = np.linalg.norm(pos[i].astype(np.float64) - np.asarray(offset) - twin_pos[j].astype(np.float64), axis=1)
        per_frame.append({"frame": k, "particles": len(common), "max_mm": float(MM * d.max()) if len(d) else 0.0,
                          "mean_mm": float(MM * d.mean()) if len(d) else 0.0})
    worst = max(per_frame, key=lambda r: r["max_mm"])
    return {"offset": list(offset), "frame0_max_mm": per_frame[0]["max_mm"],
            "max_mm": {"value": worst["max_mm"], "frame": worst["frame"]}, "end_mean_mm": per_frame[-1]["mean_mm"],
            "first_over_mm": next((r["frame"] for r in per_frame if r["max_mm"] > TWIN_MM), None),
            "particles": per_frame[-1]["particles"], "per_frame": per_frame}


def table(cases: list[dict], thresholds: dict, title: str, twins: list[dict] = ()) -> str:
    rows = [_row(c["scene"], c["simulator"], c) for c in cases]
    legend = "\n".join(f"- `{k}` = {t['value']}: {t['reason']}" for k, t in thresholds.items())
    text = (f"## Stability suite: {title}\n{tables.markdown(HEADERS, rows)}\n\nThresholds (a non-finite value always "
            f"fails):\n{legend}\n")
    if twins:
        rows = [[t["scene"], t["twin"], t["simulator"], t["particles"], f"{t['frame0_max_mm']:.3f}",
                 "none" if t["first_over_mm"] is None else t["first_over_mm"],
                 f"{t['max_mm']['value']:.3f} ({t['max_mm']['frame']})", f"{t['end_mean_mm']:.3f}"] for t in twins]
        text += (f"\nFar from the origin (float32): each moved scene's positions less its offset against its twin's, "
                 f"per frame\n{tables.markdown(TWIN_HEADERS, rows)}\n")
    return text


def _picture(spec: SceneSpec, title: str, c: dict, frame_of, out: Path) -> Path | None:
    """A failing case at the frame of its first failure, the particles named there in red."""
    if frame_of is None or not c["failures"]:
        return None
    first = c["failures"][0]
    ids, pos, vel = frame_of(first["frame"])
    finite = np.isfinite(pos).all(1) & np.isfinite(vel).all(1)
    highlight = np.isin(ids, first["particles"])[finite]
    renderer = Renderer(spec.domain().meshes(), view_bounds(spec), spec.particle_radius, title)
    return renderer.png(out / "png" / f"{c['scene']}-{c['simulator']}.png", pos[finite], vel[finite],
                        f"{c['simulator']}: {first['check']} at frame {first['frame']}", speed_scale([vel[finite]]),
                        highlight)


def run_case(cfg, tm, net, device, ref: str, name: str, spec: SceneSpec, simulator: str, thresholds: dict,
             out: Path) -> tuple[dict, Path | None, callable]:
    """One scene on one simulator: its figures, pass / fail / n/a with the failures, the failing picture, and its
    frames (frame index -> ids, positions, velocities; None where it did not run)."""
    scfg = cfg.rollout.suite
    if simulator == "learned":
        c, rows, frame_of = learned_side(net, spec, device, cfg.rollout, scfg.density_every)
    else:
        c, rows, frame_of = groundtruth_side(cfg, name, spec, scfg.density_every)
    bound = speed_bound(spec)
    c = {"scene": name, "file": ref, "simulator": simulator, "emitters": bool(spec.emitters), "speed_bound": bound,
         "boundary_guard": simulator == "learned" and cfg.rollout.boundary_guard, **c}
    if rows:
        at_rest = ref in scfg.at_rest or name in scfg.at_rest
        c["failures"] = check(c, rows, thresholds, at_rest, bound, bool(spec.emitters))
        c["status"] = "fail" if c["failures"] else "pass"
    else:  # the solver could not take the scene (n/a) or failed on it
        c["failures"] = [] if c["status"] == "n/a" else [{"check": "solver", "message": c["reason"], "frame": 0,
                                                          "particles": []}]
    who = tm.title if simulator == "learned" else "DFSPH ground truth"
    return c, _picture(spec, f"{who}: {name}", c, frame_of, out), frame_of if rows else None


def suite_specs(cfg) -> dict[str, SceneSpec]:
    """Every scene of the suite by its reference, loaded and validated before the first is rolled out."""
    scfg = cfg.rollout.suite
    return {ref: _capped(load_scene(ref, cfg.scene), scfg.max_frames) for ref in case_names(scfg.scenes)}


def run_suite(cfg, tm, source: str, device, specs: dict[str, SceneSpec]) -> Path:
    """The suite on `specs` (suite_specs)."""
    rcfg, scfg = cfg.rollout, cfg.rollout.suite
    thresholds = {k: {"value": float(t.value), "reason": t.reason} for k, t in scfg.thresholds.items()}
    # guard and sub-stepping on and off kept side by side
    label = (scfg.name + ("-boundary_guard" if rcfg.boundary_guard else "")
             + ("-substeps" if rcfg.substep_fraction is not None else ""))
    out = Paths.from_config(cfg.paths).rollouts / tm.label / label
    net = tm.net.to(device)
    cases, pictures, viewers, side_s = [], [], [], {s: 0.0 for s in scfg.simulators}
    kept, twins = {}, []  # the frames of the twin scenes, by (scene reference, simulator)
    twin_of = dict(map(tuple, scfg.twins))
    tags = {"lfcc.model": tm.label, "lfcc.model_run_id": tm.run_id or "", "lfcc.checkpoint": source,
            "lfcc.suite": scfg.name, "lfcc.device": str(device)}
    with (tracking.stage_run(cfg, "stability", run_name=f"{label}-{tm.label}", parent_run_id=tm.run_id,
                             tags=tags) as tr,
          output_folder(out, Paths.from_config(cfg.paths).rollouts, "suite folder") as new):
        names = case_names(scfg.scenes)
        for ref, name in tqdm(names.items(), desc=label, unit="scene"):
            spec, sides = specs[ref], []
            for simulator in scfg.simulators:
                t0 = time.perf_counter()
                c, picture, frame_of = run_case(cfg, tm, net, device, ref, name, spec, simulator, thresholds, new)
                side_s[simulator] += time.perf_counter() - t0
                if ref in {*twin_of, *twin_of.values()} and frame_of is not None:
                    kept[ref, simulator] = frame_of, c["frames"]
                cases.append(c)
                pictures += [picture] if picture else []
                tr.log_metrics({f"{name}.{simulator}.pass": float(c["status"] == "pass")})
                if rcfg.viewer and frame_of is not None:
                    sides.append(viewer.side_of(tm.title if simulator == "learned" else "DFSPH ground truth",
                                                frame_of, c["frames"], spec.fps))
            if sides:  # the learned rollout and the ground truth side by side, where both ran
                viewers.append(viewer.write(new / "viewer" / f"{name}.html", f"{label}: {name}", spec.domain().meshes(),
                                            view_bounds(spec), spec.particle_radius, spec.fps, sides))
        for (ref, simulator), (frame_of, frames) in kept.items():
            twin = twin_of.get(ref)
            if twin is not None and (twin, simulator) in kept:
                twin_frame_of, twin_frames = kept[twin, simulator]
                twins.append({"scene": names[ref], "twin": names[twin], "simulator": simulator,
                              **twin_difference(specs[ref].offset, frame_of, twin_frame_of, min(frames, twin_frames))})
        text = table(cases, thresholds, f"{tm.title} and the DFSPH ground truth", twins)
        timing = {s: round(v, 1) for s, v in side_s.items()}
        result = {"suite": scfg.name, "model": tm.label, "title": tm.title, "checkpoint": source,
                  "machine": machine(), "device": str(device), "max_frames": scfg.max_frames,
                  "guards": guard_settings(rcfg), "substeps": substep_settings(rcfg), "thresholds": thresholds,
                  "side_wall_s": timing, "cases": cases, "twins": twins}
        atomic_write_text(new / "stability.md", text)
        atomic_write_text(new / "stability.json", json.dumps(result, indent=1, allow_nan=True))
        for f in [new / "stability.md", new / "stability.json", *pictures, *viewers]:
            tr.log_artifact(f, scfg.name if f.suffix != ".png" else f"{scfg.name}/png")
        tr.log_metrics({f"{s}_wall_s": v for s, v in side_s.items()})
    print(text)
    print(f"wall time: {', '.join(f'{s} {v:.0f} s' for s, v in timing.items())}; written: {out}/stability.md, "
          f"stability.json{', png/' if pictures else ''}{', viewer/' if viewers else ''}")
    failed = [f"{c['scene']} ({c['simulator']})" for c in cases if c["status"] == "fail"]
    if failed:
        raise StageFailed(f"{len(failed)} of {len(cases)} cases failed: {', '.join(failed)} (see {out}/stability.md)")
    return out
