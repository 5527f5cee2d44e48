"""`lfcc rollout`: the learned simulator on one scene, measured, exported and rendered.

rollout.scene is a SceneSpec JSON or a preset name (conf/rollout/scenes/); the model is
rollout.checkpoint (pipeline.model.checkpoint.load_model). Outputs go to
<paths.rollouts>/<model label>/<scene id>/ (frames.csv, summary.json, the exports, png/,
rollout.gif) and to an MLflow rollout run nested under the model's training run. With
`+suite=...` the stage runs the stability suite instead (pipeline.rollout.stability).
"""
from __future__ import annotations

import json
from pathlib import Path

import torch

from pipeline import tables, tracking
from pipeline.timing import machine
from pipeline.model.checkpoint import load_model
from pipeline.model.factory import torch_device
from pipeline.locks import output_folder
from pipeline.paths import Paths, atomic_write_text, rollout_dir
from pipeline.rollout import stability
from pipeline.rollout.measure import csv_rows
from pipeline.rollout.run import guard_settings, load_scene, roll, substep_settings
from pipeline.scenes.spec import SceneSpec

CURVES = ("particles", "removed_total", "left_total", "max_speed", "ke", "energy")


def summary_text(spec: SceneSpec, title: str, s: dict) -> str:
    def peak(d, unit="", scale=1.0):
        return "–" if not d else f"{tables.fmt(d['value'] * scale)}{unit} (frame {d['frame']})"

    rows = [["frames", s["frames"]], ["particles (start, max)", f"{s['particles_start']}, {s['particles_max']}"],
            ["emitted, removed", f"{s['emitted']}, {s['removed']}"],
            ["first non-finite frame", s["first_nonfinite"]["frame"] if s["first_nonfinite"] else "none"],
            ["left the domain (total)", f"{100 * s['left_total']:.2f} %"],
            ["out of the domain (max per frame)", peak(s["leaving_frame"], " %", 100)],
            ["max speed (m/s)", peak(s["max_speed"])], ["energy growth", peak(s["energy_growth"], " %", 100)],
            ["compression mean (max)", peak(s["compression_mean"], " %", 100)],
            ["drift (mm, mean over particles)", peak(s["drift_mm"])],
            ["guarded by the boundary guard (total, max per frame)", f"{s['guarded']['total']}, {s['guarded']['max']}"],
            ["learned step (ms/frame)", tables.fmt(s["ms_per_frame"])],
            ["learned steps (total; frames split, most in one)",
             f"{s['substeps']['total']}; {s['substeps']['frames_split']}, {s['substeps']['max']}"]]
    return f"{title} on {spec.scene_id}\n" + tables.markdown(["measure", "value"], rows)


def rollout_one(cfg, spec: SceneSpec, tm, source: str, device) -> Path:
    rcfg = cfg.rollout
    out = rollout_dir(cfg, tm.label, spec.scene_id)
    steps = rcfg.frames or spec.num_frames - 1
    tags = {"lfcc.model": tm.label, "lfcc.scene": spec.scene_id, "lfcc.model_run_id": tm.run_id or "",
            "lfcc.checkpoint": source, "lfcc.device": str(device), "lfcc.threads": torch.get_num_threads()}
    with (tracking.stage_run(cfg, "rollout", run_name=f"rollout-{tm.label}-{spec.scene_id}",
                             parent_run_id=tm.run_id, tags=tags) as tr,
          output_folder(out, Paths.from_config(cfg.paths).rollouts, "rollout folder") as new):
        result = roll(tm.net.to(device), spec, device, rcfg, steps, new, f"{tm.title} on {spec.scene_id}")
        meta = {**machine(), "device": str(device), "model": tm.label, "title": tm.title, "checkpoint": source,
                "scene": spec.scene_id, "steps": steps, "wall_s": result.wall_s,
                "guards": guard_settings(rcfg), "substeps": substep_settings(rcfg), "viscosity": None if rcfg.viscosity is None else list(rcfg.viscosity)}
        spec.save(new / "scene.json")
        atomic_write_text(new / "frames.csv", tables.to_csv(csv_rows(result.rows)))
        atomic_write_text(new / "summary.json", json.dumps({"summary": result.summary, "meta": meta}, indent=1))
        for r in result.rows:
            tr.log_metrics({k: r[k] for k in CURVES}, step=r["frame"])
        for f in [new / "summary.json", new / "frames.csv", new / "scene.json", *result.files]:
            tr.log_artifact(f, "rollout")
    print(summary_text(spec, tm.title, result.summary))
    print(f"\nwritten: {out}/ (frames.csv, summary.json{''.join(', ' + f.name for f in result.files)})")
    if result.error is not None:
        raise result.error
    return out


def run(cfg):
    # the cheaper checks first: the device and every scene before the model is loaded
    device = torch_device(cfg.rollout.device, "rollout.device")
    suite = stability.suite_specs(cfg) if cfg.rollout.suite is not None else None
    spec = load_scene(cfg.rollout.scene, cfg.scene) if suite is None else None
    tm, source = load_model(cfg, cfg.rollout.checkpoint)
    if suite is not None:
        return stability.run_suite(cfg, tm, source, device, suite)
    return rollout_one(cfg, spec, tm, source, device)
