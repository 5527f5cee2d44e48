"""`lfcc estimate`: the viscosity of observed scenes by backpropagation through a trained model.

For each scene of the store's split (by default the 5 test sequences of dataset=viscosity_small
that differ only in viscosity) and each gradient mode (through the geometry as well, or through
the input features only), `estimate.starts` optimisations from random initial values
(pipeline.estimate.optimize). Results go to <paths.estimates>/<model>/<dataset>/ (estimate.json,
table3.md, loss.png), written into a fresh folder and swapped in when the run ends, and to an MLflow run
nested under the model's training run; `lfcc report` shows table3.md. Each (scene, mode) result is kept
as it finishes in `.<dataset>.parts/<mode>/<scene>.json` beside that folder (outside the swap), so a
killed run's finished scenes are reused by a rerun with the same settings.
"""
from __future__ import annotations

import json
import math
import statistics
import time
from pathlib import Path

import torch
from omegaconf import OmegaConf

from pipeline import locks, tables, tracking
from pipeline.errors import UserInputError
from pipeline.estimate.optimize import (Bounds, ViscosityLoss, check_start_frames, initial_values, loss_surface,
                                        optimise)
from pipeline.store.scene import load_scene
from pipeline.model.factory import torch_device
from pipeline.paths import Paths, atomic_write_text, read_json
from pipeline.store.zarr_store import Store
from pipeline.timing import machine
from pipeline.model.checkpoint import load_model

# Table 3 of Ummenhofer et al. (2020): true viscosity -> (mean estimate, mean relative error %)
PAPER_TABLE3 = {0.044: (0.027, 38.377), 0.127: (0.150, 18.542), 0.174: (0.202, 15.604), 0.233: (0.255, 9.568),
                0.269: (0.277, 3.235)}
PAPER_MEAN_ERROR = 17.075
MODE_TITLE = {"positions": "gradients through positions and features",
              "features": "gradients through input features only (the reference's op)"}


def observed_scenes(cfg) -> tuple[Store, list[str]]:
    store, ecfg = Store(cfg.dataset.store), cfg.estimate
    available = store.scenes(ecfg.split)  # a StoreError says what is wrong with the store and how to fix it
    if ecfg.scenes is None:
        chosen = available
    else:
        missing = [s for s in ecfg.scenes if s not in available]
        if missing:
            raise UserInputError(f"estimate.scenes: {', '.join(missing)} not in split {ecfg.split!r} of "
                                 f"{store.path}; it has: {', '.join(available) or 'no scenes'}")
        chosen = list(ecfg.scenes)
    if not chosen:
        raise UserInputError(f"{store.path} has no scenes in split {ecfg.split!r}: build the viscosity set with "
                             f"`lfcc data dataset=viscosity_small` or choose estimate.split / estimate.scenes")
    entries = store.manifest()["scenes"]
    for sid in chosen:
        check_start_frames(sid, entries[sid]["frames"], list(ecfg.start_frames), ecfg.steps)
    return store, chosen


def check_model(tm) -> None:
    if not tm.net.config.use_viscosity:
        raise UserInputError(f"model {tm.title!r} was trained without viscosity as an input feature "
                             f"(model.use_viscosity=false), so nothing can be estimated through it: train one "
                             f"with it, e.g. `lfcc train +experiment=viscosity_small`, and estimate with the "
                             f"same experiment")


def _relative(estimate: float, true: float | None) -> float | None:
    return None if true is None or true == 0 else abs(estimate - true) / true


def scene_summary(scene_id: str, true: float, traces: list[dict]) -> dict:
    """Mean and spread over the starts that did not diverge; the diverged ones are counted, not dropped."""
    done = [t["estimate"] for t in traces if t["estimate"] is not None]
    rel = [_relative(e, true) for e in done]
    return {"scene": scene_id, "true": true, "starts": len(traces), "diverged": len(traces) - len(done),
            "mean": statistics.fmean(done) if done else None,
            "std": statistics.pstdev(done) if len(done) > 1 else None,
            "min": min(done, default=None), "max": max(done, default=None),
            "relative_error": statistics.fmean(rel) if rel and None not in rel else None}


def settings(tm, store: Store, ecfg) -> dict:
    """What a finished (scene, mode) result depends on: a rerun with the same reuses it."""
    chosen = OmegaConf.to_container(ecfg, resolve=True)
    return {"model": tm.label, "iteration": tm.iteration, "model_run_id": tm.run_id, "store": store.label,
            **{k: v for k, v in chosen.items() if k not in ("gradients", "scenes", "device", "checkpoint")}}


def estimate_scene(net, store: Store, scene_id: str, index: int, cfg, device, parts: Path, key: dict) -> list[dict]:
    """One result per gradient mode, each kept in parts/<mode>/<scene>.json (a rerun with the same settings
    reuses it, so modes can run in separate processes); the loss surface, the same in every mode, once."""
    ecfg = cfg.estimate
    scene = load_scene(store, scene_id, device)
    bounds, results, surface = Bounds(*ecfg.bounds), [], None
    for mode in ecfg.gradients:
        part = parts / mode / f"{scene_id}.json"
        done = read_json(part, "delete it, and rerun to estimate that scene again") if part.exists() else None
        if done is not None and done["settings"] == key:
            print(f"  {scene_id} [{mode}]: finished earlier with the same settings ({part})", flush=True)
            results.append(done["result"])
            continue
        loss_fn = ViscosityLoss(net, scene, list(ecfg.start_frames), ecfg.steps, mode == "positions", device)
        if surface is None:
            surface = loss_surface(loss_fn, bounds, ecfg.surface_points) if ecfg.surface_points else []
        traces = []
        for k, initial in enumerate(initial_values(ecfg, index)):
            t0 = time.perf_counter()
            trace = optimise(loss_fn, bounds, initial, ecfg).as_dict()
            trace["wall_s"] = time.perf_counter() - t0
            traces.append(trace)
            print(f"  {scene_id} [{mode}] start {k + 1}/{ecfg.starts}: {_progress(trace, scene.viscosity)}, "
                  f"{trace['wall_s']:.1f} s", flush=True)
        result = {**scene_summary(scene_id, scene.viscosity, traces), "mode": mode,
                  "surface_min": min(surface, key=lambda p: p[1])[0] if surface else None,
                  "particles": int(scene.positions.shape[1]), "start_frames": loss_fn.starts, "surface": surface,
                  "traces": traces, "wall_s": sum(t["wall_s"] for t in traces)}
        atomic_write_text(part, json.dumps({"settings": key, "result": result}, indent=1))
        results.append(result)
    return results


def _progress(trace: dict, true: float) -> str:
    est = trace["estimate"]
    if est is None:
        return f"{trace['status']}: {trace['reason']}"
    return (f"nu {trace['initial']:.3f} -> {est:.3f} (true {true:.3f}, {100 * _relative(est, true):.1f} %), "
            f"{trace['evaluations']} evaluations, {trace['status']}")


def _cell(value: float | None, digits: int = 3) -> str:
    return tables.fmt(value, digits)


def _estimate_cell(s: dict) -> str:
    text = _cell(s["mean"])
    return text + (f" ({s['diverged']} of {s['starts']} diverged)" if s["diverged"] else "")


def table3(results: list[dict], modes: list[str]) -> str:
    """The paper's Table 3 layout: a column per scene (its true viscosity), our rows per mode beside the paper's."""
    first = [r for r in results if r["mode"] == modes[0]]
    trues = [r["true"] for r in first]
    paper = [PAPER_TABLE3.get(round(t, 3)) for t in trues]
    rows = [["GT viscosity", *(_cell(t) for t in trues), "*Mean*"]]
    if all(paper):
        rows += [["Avg. estimated viscosity (paper)", *(_cell(p[0]) for p in paper), ""],
                 ["Avg. relative error % (paper)", *(_cell(p[1]) for p in paper), _cell(PAPER_MEAN_ERROR)]]
    for mode in modes:
        mine = [r for r in results if r["mode"] == mode]
        rel = [r["relative_error"] for r in mine]
        mean = statistics.fmean(rel) if rel and None not in rel else None
        rows += [[f"Avg. estimated viscosity (ours, {mode})", *(_estimate_cell(r) for r in mine), ""],
                 [f"Spread: std [min, max] (ours, {mode})",
                  *(f"{_cell(r['std'])} [{_cell(r['min'])}, {_cell(r['max'])}]" for r in mine), ""],
                 [f"Avg. relative error % (ours, {mode})",
                  *(_cell(None if e is None else 100 * e) for e in rel), _cell(None if mean is None else 100 * mean)]]
        if all(r["surface"] for r in mine):
            rows.append([f"Loss-surface minimum on the grid (ours, {mode})", *(_cell(r["surface_min"]) for r in mine), ""])
    return tables.markdown(["", *(r["scene"] for r in first), ""], rows)


def plot(results: list[dict], modes: list[str], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scenes = list(dict.fromkeys(r["scene"] for r in results))
    fig, axes = plt.subplots(len(modes), len(scenes), figsize=(3.2 * len(scenes), 2.8 * len(modes)), squeeze=False)
    for r in results:
        ax = axes[modes.index(r["mode"])][scenes.index(r["scene"])]
        if r["surface"]:
            nu, loss = zip(*r["surface"])
            ax.plot(nu, loss, "k-", lw=1, label="loss(nu)")
        for t in r["traces"]:
            ax.plot(t["nu"], t["loss"], ".-", ms=2, lw=0.6, alpha=0.7, color="tab:red" if t["estimate"] is None
                    else "tab:blue")
        ax.axvline(r["true"], color="tab:green", lw=1, label="true nu")
        ax.set_yscale("log")
        ax.set_title(f"{r['scene']} [{r['mode']}]", fontsize=8)
        ax.set_xlabel("nu", fontsize=8)
    axes[0][0].set_ylabel("loss (mm^2)")
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=90)
    plt.close(fig)
    tmp.replace(path)
    return path


def header(tm, store: Store, cfg, results: list[dict], wall_s: float) -> str:
    e = cfg.estimate
    return (f"Table 3: viscosity estimated by backpropagation through {tm.title} (iteration {tm.iteration}) on "
            f"{store.label}, {e.split} split. Each scene: {e.starts} random initial values in "
            f"[{e.init_range[0]}, {e.init_range[1]}], nu kept in ({e.bounds[0]}, {e.bounds[1]}) by a sigmoid, "
            f"L-BFGS for up to {e.iterations} iterations; loss: mean squared particle distance "
            f"over {e.steps} learned steps from each of frames {list(e.start_frames)}. Relative error: mean "
            f"over the starts of |estimate - true| / true. Modes: "
            + "; ".join(f"{m}: {MODE_TITLE[m]}" for m in e.gradients)
            + f". Optimisation time: {sum(r['wall_s'] for r in results):.0f} s summed over the scenes and modes "
            f"(this run: {wall_s:.0f} s; results of earlier runs reused).")


def run(cfg) -> Path:
    ecfg = cfg.estimate
    device = torch_device(ecfg.device, "estimate.device")  # the cheaper checks first
    store, scene_ids = observed_scenes(cfg)
    tm, source = load_model(cfg, ecfg.checkpoint)
    check_model(tm)
    net = tm.net.to(device)
    for p in net.parameters():  # nu is the only thing optimised
        p.requires_grad_(False)
    estimates = Paths.from_config(cfg.paths).estimates
    out = estimates / tm.label / store.label
    parts = out.with_name(f".{out.name}.parts")
    modes, key = list(ecfg.gradients), settings(tm, store, ecfg)
    tags = {"lfcc.model": tm.label, "lfcc.dataset": store.label, "lfcc.model_run_id": tm.run_id or "",
            "lfcc.checkpoint": source, "lfcc.device": str(device), "lfcc.threads": torch.get_num_threads()}
    with (locks.output_folder(out, estimates, "estimate folder") as new,
          tracking.stage_run(cfg, "estimate", run_name=f"estimate-{tm.label}", parent_run_id=tm.run_id,
                             tags=tags) as tr):
        start, results = time.perf_counter(), []
        print("lfcc estimate: " + "; ".join(f"{m}: {MODE_TITLE[m]}" for m in modes), flush=True)
        for index, sid in enumerate(scene_ids):
            for r in estimate_scene(net, store, sid, index, cfg, device, parts, key):
                results.append(r)
                tr.log_metrics({f"{r['mode']}_{sid}_{k}": r[k] for k in ("mean", "relative_error", "diverged")
                                if r[k] is not None and math.isfinite(r[k])})
        wall_s = time.perf_counter() - start
        text = header(tm, store, cfg, results, wall_s) + "\n\n" + table3(results, modes)
        meta = {**machine(), "device": str(device), "model": tm.label, "title": tm.title, "checkpoint": source,
                "iteration": tm.iteration, "model_run_id": tm.run_id, "store": str(store.path), "wall_s": wall_s,
                "estimate": OmegaConf.to_container(ecfg, resolve=True)}
        atomic_write_text(new / "estimate.json", json.dumps({"meta": meta, "scenes": results}, indent=1))
        atomic_write_text(new / "table3.md", "## Table 3: viscosity estimation\n\n" + text + "\n")
        for f in [new / "estimate.json", new / "table3.md", plot(results, modes, new / "loss.png")]:
            tr.log_artifact(f, "estimate")
    print(f"\n{text}\n\nwritten: {out}/ (estimate.json, table3.md, loss.png)")
    return out / "table3.md"
