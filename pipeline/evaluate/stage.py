"""`lfcc eval`: a trained model on a store's split, as in the paper's Tables 1 and 2, plus rollouts.

Results go to <eval>/<dataset>-v<version>/<model>/<split>/ (metrics.json, nstep.csv,
rollout.csv, tables.md), to an MLflow eval run nested under the model's training run,
and as eval_<split>_* metrics on the training run itself.
"""
from __future__ import annotations

import json
import math
import statistics
from pathlib import Path

import torch
from tqdm import tqdm

from pipeline import tables, tracking
from pipeline.timing import machine
from pipeline.errors import UserInputError
from pipeline.evaluate import protocol
from pipeline.evaluate.held_out import held_out_tag, held_out_warning, trained_on
from pipeline.store.scene import load_scene
from pipeline.model.checkpoint import TrainedModel, load_model
from pipeline.model.factory import torch_device
from pipeline.paths import atomic_write_text, eval_dir
from pipeline.store.zarr_store import Store

BASELINES = ("baseline", "baseline_end")
HORIZON_KEYS = ("error_mm", "chamfer_mm", "density_error", "compression_pred", "compression_gt", "ke_error", "outside")


class EvalInputError(UserInputError):
    """Something eval was pointed at is missing or wrong; the message says what and how to fix it."""


def test_scenes(cfg) -> tuple[Store, list[str]]:
    store = Store(cfg.dataset.store)
    scenes = store.scenes(cfg.eval.split)  # a StoreError says what is wrong with the store and how to fix it
    if not scenes:
        raise EvalInputError(f"{store.path} has no complete scenes in split {cfg.eval.split!r}; build the store "
                             f"with `lfcc data` or choose eval.split=train|valid|test")
    return store, scenes[:cfg.eval.max_scenes] if cfg.eval.max_scenes else scenes


def check_radius(tm: TrainedModel, store: Store, split: str) -> None:
    """A model sized for one particle radius scores nothing meaningful on another: refused."""
    radius = tm.config["model"]["particle_radius"]
    other = store.other_radii(split, radius)
    if other:
        raise EvalInputError(f"{tm.label} was trained with model.particle_radius={radius:g}, but the {split} scenes "
                             f"of {store.path} have particle radius {', '.join(f'{r:g}' for r in other)}: evaluate "
                             f"a model trained on them (`lfcc train model.particle_radius={other[0]:g}` with this "
                             "dataset.store)")


def _mean(values) -> float | None:
    values = list(values)
    return sum(values) / len(values) if values else None


def evaluate_scene(model, store: Store, scene_id: str, ecfg, device) -> dict:
    scene = load_scene(store, scene_id, device)
    stepper = protocol.Stepper(model, scene, device)
    frames = scene.num_frames
    stride = protocol.stride_frames(frames, ecfg.init_stride)
    end = protocol.end_frames(frames, ecfg.sequence_end_frames)
    rows, first_nonfinite, step_ms = protocol.rollout(stepper, ecfg.init_stride, list(ecfg.horizons))
    baseline = protocol.GravityOnly(scene, device)
    return {"scene": scene_id, "frames": frames, "particles": int(scene.positions.shape[1]),
            "baseline": protocol.two_step_errors(baseline, stride),
            "baseline_end": protocol.two_step_errors(baseline, end),
            "nstep": protocol.two_step_errors(stepper, stride, list(ecfg.restart_horizons)), "end": protocol.two_step_errors(stepper, end),
            "rollout": rows, "first_nonfinite": first_nonfinite,
            "rollout_step_ms": statistics.median(step_ms[1:] or step_ms),
            "timing": protocol.timing(stepper, frames // 2, ecfg.timing_repeats)}


def _at_horizon(scene: dict, h: int, key: str) -> float | None:
    """A scene's value at frame h; nan when the rollout went non-finite before h, None when h is past its end."""
    if h >= scene["frames"]:
        return None
    if scene["first_nonfinite"] is not None and h >= scene["first_nonfinite"]:
        return math.nan
    return scene["rollout"][h - 1].get(key)


def summarize(scenes: list[dict], horizons: list[int]) -> dict:
    """Means over (scene, frame) for the two-step errors, over scenes for timing and rollouts."""
    nstep = [r for s in scenes for r in s["nstep"]]
    end = [r for s in scenes for r in s["end"]]
    summary = {"scenes": len(scenes), "n1_mm": _mean(r["n1_mm"] for r in nstep),
               "n2_mm": _mean(r["n2_mm"] for r in nstep), "end_n1_mm": _mean(r["n1_mm"] for r in end),
               "end_n2_mm": _mean(r["n2_mm"] for r in end),
               "baseline_n1_mm": _mean(r["n1_mm"] for s in scenes for r in s.get("baseline", [])),
               "baseline_n2_mm": _mean(r["n2_mm"] for s in scenes for r in s.get("baseline", [])),
               "baseline_end_n1_mm": _mean(r["n1_mm"] for s in scenes for r in s.get("baseline_end", [])),
               "baseline_end_n2_mm": _mean(r["n2_mm"] for s in scenes for r in s.get("baseline_end", [])),
               "inference_ms": _mean(s["timing"]["inference_ms"] for s in scenes),
               "nns_ms": _mean(s["timing"]["nns_ms"] for s in scenes),
               "rollout_step_ms": _mean(s["rollout_step_ms"] for s in scenes),
               "particles": _mean(s["particles"] for s in scenes),
               "rollout_mean_mm": _mean(math.nan if s["first_nonfinite"] else _mean(r["error_mm"] for r in s["rollout"])
                                        for s in scenes),
               "outside_max": max((r["outside"] for s in scenes for r in s["rollout"]), default=None),
               "diverged_scenes": sum(s["first_nonfinite"] is not None for s in scenes),
               "first_nonfinite_frame": min((s["first_nonfinite"] for s in scenes if s["first_nonfinite"]),
                                            default=None)}
    for key in sorted({k for r in nstep for k in r if k.startswith("h") and k.endswith("_mm")}):
        summary[f"restart_{key}"] = _mean(r[key] for r in nstep if r[key] is not None)
    for h in horizons:
        for key in HORIZON_KEYS:
            values = [v for s in scenes if (v := _at_horizon(s, h, key)) is not None]
            if values:
                summary[f"h{h}_{key}"] = _mean(values)
    return summary


def report_tables(label: str, summary: dict, meta: dict, horizons: list[int]) -> str:
    s = summary
    t1 = tables.markdown(["model", "n+1 (mm)", "n+2 (mm)", "inference (ms/frame)", "NNS (ms/frame)", "particles",
                          "threads", "device"],
                         [[label, s["n1_mm"], s["n2_mm"], s["inference_ms"], s["nns_ms"], round(s["particles"]),
                           meta["threads"], meta["device"]],
                          ["gravity only (no network)", s["baseline_n1_mm"], s["baseline_n2_mm"], *[None] * 5]])
    t2 = tables.markdown(["model", "n+1 (mm)", "n+2 (mm)", "seq. end n+1 (mm)", "seq. end n+2 (mm)"],
                         [[label, s["n1_mm"], s["n2_mm"], s["end_n1_mm"], s["end_n2_mm"]],
                          ["gravity only (no network)", s["baseline_n1_mm"], s["baseline_n2_mm"],
                           s["baseline_end_n1_mm"], s["baseline_end_n2_mm"]]])
    rows = [[h, s.get(f"h{h}_error_mm"), s.get(f"h{h}_chamfer_mm"), s.get(f"h{h}_density_error"),
             s.get(f"h{h}_ke_error"), s.get(f"h{h}_outside")] for h in horizons]
    t3 = tables.markdown(["rollout frame", "error (mm)", "Chamfer (mm)", "density error", "KE error (J/kg)",
                          "outside (fraction)"], rows)
    nonfinite = s["first_nonfinite_frame"]
    return (f"Table 1 (protocol of the paper: from every {meta['init_stride']}th ground-truth frame)\n{t1}\n\n"
            f"Table 2 (sequence end: the last {meta['sequence_end_frames']} frames of each sequence)\n{t2}\n\n"
            f"Rollout from frame 0 ({s['scenes']} scenes; mean error over the whole rollout "
            f"{tables.fmt(s['rollout_mean_mm'])} mm; first non-finite frame: {nonfinite or 'none'})\n{t3}")


def write_outputs(out: Path, result: dict, text: str) -> list[Path]:
    scenes = result.pop("per_scene")
    kinds = {"stride": "nstep", "end": "end", "gravity_only": "baseline", "gravity_only_end": "baseline_end"}
    nstep = [{"kind": kind, **r} for s in scenes for kind, key in kinds.items() for r in s[key]]
    rollout = [r for s in scenes for r in s["rollout"]]
    result["per_scene"] = [{k: v for k, v in s.items() if k not in ("nstep", "end", "rollout", *BASELINES)}
                           for s in scenes]
    files = {"metrics.json": json.dumps(result, indent=1, allow_nan=True), "nstep.csv": tables.to_csv(nstep),
             "rollout.csv": tables.to_csv(rollout), "tables.md": text + "\n"}
    for name, body in files.items():
        atomic_write_text(out / name, body)
    return [out / name for name in files]


def rollout_curve(scenes: list[dict]) -> dict[int, float]:
    """Mean position error over scenes at each rollout frame (for the MLflow curve)."""
    by_frame: dict[int, list[float]] = {}
    for s in scenes:
        for r in s["rollout"]:
            by_frame.setdefault(r["frame"], []).append(r["error_mm"])
    return {k: sum(v) / len(v) for k, v in sorted(by_frame.items())}


def evaluate(cfg, tm: TrainedModel, checkpoint: str, store: Store, scene_ids: list[str], device,
             tr) -> tuple[dict, str]:
    net = tm.net.to(device)
    ecfg = cfg.eval
    per_scene = [evaluate_scene(net, store, sid, ecfg, device) for sid in tqdm(scene_ids, desc="scenes", unit="scene")]
    summary = summarize(per_scene, list(ecfg.horizons))
    meta = {**machine(), "device": str(device), "model": tm.label, "title": tm.title, "checkpoint": checkpoint,
            "iteration": tm.iteration, "model_run_id": tm.run_id, "store": str(store.path),
            "split": ecfg.split, "init_stride": ecfg.init_stride, "sequence_end_frames": ecfg.sequence_end_frames,
            "timing_repeats": ecfg.timing_repeats, "model_config": tm.config["model"],
            "parameters": sum(p.numel() for p in net.parameters())}
    for frame, err in rollout_curve(per_scene).items():
        tr.log_metric("rollout_error_mm", err, step=frame)
    tr.log_metrics({k: v for k, v in summary.items() if v is not None})
    return {"summary": summary, "meta": meta, "per_scene": per_scene}, report_tables(tm.title, summary, meta,
                                                                                      list(ecfg.horizons))


def run(cfg) -> Path:
    tm, checkpoint = load_model(cfg, cfg.eval.checkpoint)
    store, scene_ids = test_scenes(cfg)
    check_radius(tm, store, cfg.eval.split)
    seen = trained_on(tm, store, scene_ids)
    dataset = store.label
    out = eval_dir(cfg, dataset, tm.label, cfg.eval.split)
    device = torch_device(cfg.eval.device, "eval.device")
    tags = {"lfcc.model": tm.label, "lfcc.dataset": dataset, "lfcc.split": cfg.eval.split,
            "lfcc.model_run_id": tm.run_id or "", "lfcc.checkpoint": checkpoint, "lfcc.device": str(device),
            "lfcc.threads": torch.get_num_threads(), "lfcc.held_out": held_out_tag(seen)}
    with tracking.stage_run(cfg, "eval", run_name=f"eval-{tm.label}", parent_run_id=tm.run_id, tags=tags) as tr:
        result, text = evaluate(cfg, tm, checkpoint, store, scene_ids, device, tr)
        result["meta"]["trained_on"] = seen
        text = f"{text}\n\n{held_out_warning(seen, tm.label)}" if seen else text
        files = write_outputs(out, result, text)
        for f in files:
            tr.log_artifact(f, "eval")
        summary = {f"eval_{cfg.eval.split}_{k}": v for k, v in result["summary"].items() if v is not None}
        tracking.log_to_run(cfg, tm.run_id, summary, [out / "metrics.json"], f"eval/{dataset}/{cfg.eval.split}")
    print(f"\nlfcc eval: {tm.label} (iteration {tm.iteration}) on {cfg.eval.split} of {result['meta']['store']}\n")
    print(text)
    print(f"\nwritten: {out}/metrics.json, nstep.csv, rollout.csv, tables.md")
    return out / "metrics.json"
