"""`lfcc report +sweep=...`: measure error against time per frame for learned models and DFSPH settings.

All points are compared with one tight-tolerance DFSPH run of the same test scenes
(report.sweep.reference), kept as a store of its own (<dataset>-reference), by one protocol,
the paper's Table 1 restarts: from the reference's frame n (every report.sweep.init_stride-th
frame) predict n+1, n+2 and, rolling on, n+h for each of report.sweep.horizons; error = mean
particle distance to the reference at that frame, averaged over starts and scenes (with its
std and 10-90 % range):
- a DFSPH setting is restarted from the reference's stored frame and solver state (particle
  order and warm starts, worker.py), one worker process per start; its time per frame is the
  median over repeated free runs of the whole sequence (boundary map excluded), whose
  whole-sequence mean distance is kept as a secondary, chaos-dominated column;
- a learned model is trained (`lfcc train`, unless it names eval.checkpoint, e.g. the published
  dlf: weights) and evaluated by `lfcc eval` on the reference store with the same starts;
  time = its inference time per frame;
- the noise floor: the reference restarted from its own stored state, from its frames alone,
  and with another thread count.
Every simulation and training resumes: a rerun redoes only what is missing.
"""
from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from dataclasses import asdict
from pathlib import Path

import numpy as np
from omegaconf import OmegaConf
from tqdm import tqdm

from pipeline.groundtruth import effect_costs
from pipeline.timing import machine
from pipeline import config
from pipeline.config import ConfigError, ModelConfig, SolverConfig
from pipeline.evaluate.held_out import held_out_warning
from pipeline.evaluate.protocol import stride_frames
from pipeline.groundtruth.jobs import simulate
from pipeline.model.checkpoint import model_label
from pipeline.paths import CONF_DIR, Paths, atomic_write_text, eval_dir, model_dir, read_json, safe_name
from pipeline.report import accuracy_cost, scaling
from pipeline.scenes.spec import SceneSpec
from pipeline.store.zarr_store import Store, StoreError, write_job

LFCC = [sys.executable, "-m", "pipeline.cli"]
SHARED_GROUPS = ("dataset", "paths", "tracking", "scene")  # the report's overrides its train/eval runs share


def shared_overrides() -> list[str]:
    """The report's own command-line overrides of the data set, paths and tracking, for its child runs."""
    command = config.running_command()
    if command is None:  # not under a Hydra app: the defaults
        return []
    task, choices = command
    keep = [o for o in task if o.lstrip("+~").split("=")[0].split(".")[0] in SHARED_GROUPS]
    chosen = [] if any(o.startswith("dataset=") for o in keep) else [f"dataset={choices['dataset']}"]
    return [*chosen, *keep]


def frame_errors_mm(positions: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Mean particle distance between two runs of one scene [F, N, 3] at frames 1, 2, ... (mm)."""
    return np.linalg.norm(positions[1:].astype(np.float64) - reference[1:], axis=-1).mean(axis=1) * 1000


def error_keys(horizons: list[int]) -> list[str]:
    """The restart errors every point reports: n+1, n+2, then the further horizons."""
    return ["n1_mm", "n2_mm", *(f"h{h}_mm" for h in sorted(set(horizons)) if h > 2)]


def spread(values) -> dict:
    """Mean, std and 10-90 % range of the finite values, with their count (and how many were not finite)."""
    v = np.asarray([x for x in values if x is not None], dtype=np.float64)
    ok = v[np.isfinite(v)]
    if not len(ok):
        return {"mean": math.nan, "std": math.nan, "p10": math.nan, "p90": math.nan, "count": 0,
                "nonfinite": int(len(v))}
    return {"mean": float(ok.mean()), "std": float(ok.std()), "p10": float(np.percentile(ok, 10)),
            "p90": float(np.percentile(ok, 90)), "count": int(len(ok)), "nonfinite": int(len(v) - len(ok))}


def restart_rows(label: str, solver: dict, specs: list[SceneSpec], jobs: Path, refs: dict[str, Path],
                 starts: dict[str, list[int]], horizons: list[int], solver_state: bool) -> list[dict] | str:
    """Per (scene, start) restart errors of one DFSPH setting against the reference, or why it failed."""
    keys, rows = error_keys(horizons), []
    reach = max([2, *horizons])
    for spec in specs:
        reference = np.load(refs[spec.scene_id] / "positions.npy", mmap_mode="r")
        for n in starts[spec.scene_id]:
            # no further than the reference's last frame: nothing past it can be scored
            task = {"restart": {"source": str(refs[spec.scene_id]), "start": n,
                                "frames": min(reach, len(reference) - 1 - n),
                                "solver_state": solver_state}}
            job = jobs / label / spec.scene_id / f"restart{n:05d}"
            result = simulate(job, spec, solver, task)
            if result["status"] != "ok":
                return f"failed: restart at frame {n} of {spec.scene_id}: {result['error']}"
            got = np.load(job / "positions.npy")
            row = {"scene": spec.scene_id, "frame": n}
            for key in keys:
                k = 1 if key == "n1_mm" else 2 if key == "n2_mm" else int(key[1:-3])
                row[key] = (float(np.linalg.norm(got[k].astype(np.float64) - reference[n + k], axis=1).mean() * 1000)
                            if n + k <= result["last"] else None)
            rows.append(row)
    return rows


def with_errors(point: dict, rows: list[dict], horizons: list[int]) -> dict:
    """The point with the spread of each restart error over its (scene, start) rows."""
    return point | {"status": "ok", "errors": {k: spread(r[k] for r in rows) for k in error_keys(horizons)},
                    "starts": len(rows)}


def _ms_per_frame(result: dict) -> float:
    return 1000 * result["stepping_s"] / max(1, result["frames"] - 2)


def dfsph_point(label: str, solver: dict, specs: list[SceneSpec], jobs: Path, refs: dict[str, Path],
                starts: dict[str, list[int]], sw) -> dict:
    """Restart errors, and the time per frame from `repeats` free runs of each scene (their median and range)."""
    point = {"kind": "dfsph", "label": label, "threads": solver["threads"], "solver": solver}
    sequence, per_repeat, same = [], [], True
    for spec in specs:
        runs = [jobs / label / spec.scene_id / f"run{r}" for r in range(sw.repeats)]
        results = [simulate(job, spec, solver) for job in runs]
        failed = [r for r in results if r["status"] != "ok"]
        if failed:
            return point | {"status": f"failed: {failed[0]['error']}"}
        first = np.load(runs[0] / "positions.npy")
        sequence.append(frame_errors_mm(first, np.load(refs[spec.scene_id] / "positions.npy")).mean())
        per_repeat.append([_ms_per_frame(r) for r in results])
        same = same and all(np.array_equal(first, np.load(job / "positions.npy")) for job in runs[1:])
    rows = restart_rows(label, solver, specs, jobs, refs, starts, list(sw.horizons), solver_state=True)
    if isinstance(rows, str):
        return point | {"status": rows}
    times = np.asarray(per_repeat).mean(axis=0)  # each repeat's mean over scenes
    return with_errors(point, rows, list(sw.horizons)) | {
        "time_ms": float(np.median(times)), "time_range_ms": [float(times.min()), float(times.max())],
        "sequence_mean_mm": float(np.mean(sequence)), "repeats": sw.repeats, "bitwise_repeatable": same}


def floor_points(reference: dict, specs, jobs: Path, refs, starts, sw) -> list[dict]:
    """What no simulator can beat: the reference restarted from its own stored state (with and without its
    solver state) and restarted with another thread count."""
    threads = 2 if reference["threads"] == 1 else 1
    variants = [("reference restarted (frames + solver state)", reference, True),
                ("reference restarted (frames only)", reference, False),
                (f"reference on {threads} threads (frames + solver state)", {**reference, "threads": threads}, True)]
    points = []
    for label, solver, state in variants:
        point = {"kind": "floor", "label": label, "threads": solver["threads"], "solver_state": state}
        rows = restart_rows(f"floor-{len(points)}", solver, specs, jobs, refs, starts, list(sw.horizons), state)
        points.append(point | {"status": rows} if isinstance(rows, str) else with_errors(point, rows, list(sw.horizons)))
    return points


def _lfcc(args: list[str], log: Path) -> int:
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "w") as f:
        return subprocess.run([*LFCC, *args], stdout=f, stderr=subprocess.STDOUT).returncode


def _nstep_rows(path: Path, keys: list[str]) -> list[dict]:
    """eval's per-(scene, start) restart errors (nstep.csv rows of kind stride)."""
    with open(path) as f:
        rows = [r for r in csv.DictReader(f) if r["kind"] == "stride"]
    return [{"scene": r["scene"], "frame": int(r["frame"]),
             **{k: float(r[k]) if r.get(k) not in (None, "") else None for k in keys}} for r in rows]


def training_overrides(overrides: list[str]) -> list[str]:
    """A learned point's overrides less how its model runs (model.precision, model.chunk_queries: eval's alone;
    training refuses bf16), so a point such as [model.precision=bf16] trains the fp32 model it evaluates."""
    runtime = tuple(f"model.{k}=" for k in ModelConfig.RUNTIME_KEYS)
    return [o for o in overrides if not o.lstrip("+").startswith(runtime)]


def _given_checkpoint(overrides: list[str]) -> str | None:
    """The checkpoint a learned point names (eval.checkpoint=...), if it is not to be trained."""
    return next((o.split("=", 1)[1] for o in overrides if o.startswith("eval.checkpoint=")), None)


def _train_args(cfg, label: str, overrides: list[str], shared: list[str]) -> list[str]:
    sw = cfg.report.sweep
    return [*shared, *sw.train_overrides, *training_overrides(overrides), f"tracking.run_name={sw.name}-{label}"]


def _eval_args(cfg, label: str, overrides: list[str], shared: list[str], checkpoint: str, ref_store: Path) -> list[str]:
    sw = cfg.report.sweep
    return [*shared, *[o for o in overrides if not o.startswith("eval.checkpoint=")],
            f"tracking.run_name={sw.name}-{label}", f"eval.checkpoint={checkpoint}", f"dataset.store={ref_store}",
            f"eval.split={cfg.report.split}", f"eval.max_scenes={sw.max_scenes}", f"eval.init_stride={sw.init_stride}",
            f"eval.restart_horizons=[{','.join(map(str, sw.horizons))}]"]


def _composed(config_name: str, overrides: list[str]):
    """A stage's config as its command composes it, inside this Hydra app or, outside one, from conf/."""
    from hydra import compose, initialize_config_dir

    if config.running_command() is not None:
        return compose(config_name=config_name, overrides=overrides)
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return compose(config_name=config_name, overrides=overrides)


def check_learned_points(cfg, shared: list[str], ref_store: Path) -> None:
    """Each learned point's `lfcc train` and `lfcc eval` configs composed and validated before the first
    simulation, so a misspelt key stops the sweep at once (ConfigError naming the point)."""
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    for label, overrides in cfg.report.sweep.learned.items():
        overrides = list(overrides)
        checkpoint = _given_checkpoint(overrides)
        runs = {} if checkpoint else {"train": _train_args(cfg, label, overrides, shared)}
        runs["eval"] = _eval_args(cfg, label, overrides, shared, checkpoint or "last.pt", ref_store)
        for stage, args in runs.items():
            try:
                config.validate(_composed(stage, args))
            except (HydraException, OmegaConfBaseException, ValueError) as err:
                raise ConfigError(f"report.sweep.learned.{label}={overrides}: `lfcc {stage}` refuses it: "
                                  f"{' '.join(str(err).split())}") from None


def learned_point(cfg, label: str, overrides: list[str], shared: list[str], ref_store: Store, logs: Path) -> dict:
    """A model trained by `lfcc train` (or given by eval.checkpoint=...) and scored by `lfcc eval`."""
    sw = cfg.report.sweep
    name = f"{sw.name}-{label}"
    point = {"kind": "learned", "label": label}
    checkpoint = _given_checkpoint(overrides)
    if checkpoint is None:
        code = _lfcc(["train", *_train_args(cfg, label, overrides, shared)], logs / f"{label}-train.log")
        if code != 0:
            return point | {"status": f"lfcc train exited {code} (log: {logs / f'{label}-train.log'})"}
        checkpoint = str(model_dir(cfg, name) / "last.pt")
    code = _lfcc(["eval", *_eval_args(cfg, label, overrides, shared, checkpoint, ref_store.path)],
                 logs / f"{label}-eval.log")
    if code != 0:
        return point | {"status": f"lfcc eval exited {code} (log: {logs / f'{label}-eval.log'})"}
    out = eval_dir(cfg, ref_store.label, model_label(cfg, checkpoint), cfg.report.split)
    result = read_json(out / "metrics.json", f"rerun the sweep: it evaluates {label} again")
    s, meta = result["summary"], result["meta"]
    rows = _nstep_rows(out / "nstep.csv", error_keys(list(sw.horizons)))
    timing = [p["timing"] for p in result["per_scene"]]
    return with_errors(point, rows, list(sw.horizons)) | {
        "time_ms": s["inference_ms"], "nns_ms": s["nns_ms"], "sequence_mean_mm": s["rollout_mean_mm"],
        "time_range_ms": [min(t["inference_range_ms"][0] for t in timing), max(t["inference_range_ms"][1] for t in timing)],
        "threads": meta["threads"], "device": meta["device"], "parameters": meta["parameters"],
        "iterations": meta["iteration"], "title": meta.get("title"), "checkpoint": meta["checkpoint"],
        "scenes": [p["scene"] for p in result["per_scene"]], "trained_on": meta.get("trained_on", [])}


def reference_path(store: Store) -> Path:
    """Where the sweep keeps its reference runs: a store beside the data set's, <dataset>-v<version>-reference."""
    m = store.manifest()
    return store.path.with_name(f"{m['dataset']}-v{m['dataset_version']}-reference.zarr")


def reference_store(cfg, store: Store, specs: list[SceneSpec], solver: dict, jobs: Path,
                    starts: dict[str, list[int]]) -> tuple[Store, dict]:
    """The reference runs of the sweep's scenes (with their solver state at the starts) as a store of their
    own, and each scene's job folder."""
    m = store.manifest()
    ref = Store(reference_path(store))
    refs = {}
    with ref.writing():
        ref.create(f"{m['dataset']}-reference", m["dataset_version"])
        for spec in specs:
            job = jobs / "reference" / spec.scene_id
            result = simulate(job, spec, solver, {"record_state": starts[spec.scene_id]})
            if result["status"] != "ok":
                raise RuntimeError(f"the reference run of {spec.scene_id} failed: {result['error']} "
                                   f"(log: {result.get('log')}); loosen report.sweep.reference")
            entry = ref.manifest()["scenes"].get(spec.scene_id, {})
            if not (ref.is_complete(spec.scene_id) and entry.get("job_key") == result["job_key"]):
                write_job(ref, spec, job, result, cfg.dataset.frames_per_chunk)
            refs[spec.scene_id] = job
    return ref, refs


def sweep_scenes(cfg, store: Store) -> tuple[list[SceneSpec], dict]:
    """The sweep's scenes (the first report.sweep.max_scenes of the split whose particle count is in
    report.sweep.particles) and the data set's solver settings."""
    sw = cfg.report.sweep
    manifest = store.manifest()["scenes"]
    low, high = sw.particles or (0, math.inf)
    split = store.scenes(cfg.report.split)
    scene_ids = [s for s in split if low <= manifest[s]["particles"] <= high][:sw.max_scenes]
    if not scene_ids:
        raise ValueError(f"{store.path} has no complete {cfg.report.split} scenes"
                         + (f" of {low}-{high} fluid particles ({len(split)} outside that range): add test scenes"
                            if split else ": build it with `lfcc data`"))
    specs = [SceneSpec.from_dict(store.open_scene(s).attrs["spec"]) for s in scene_ids]
    # settings added since the store was built (the blow-up thresholds) take today's defaults
    return specs, {**asdict(SolverConfig()), **store.open_scene(scene_ids[0]).attrs["solver"]}


def run_sweep(cfg, tr, out: Path) -> Path:
    """Measure every point; writes points.json (and effects.json, scaling.json) into out, the fresh folder that
    becomes <reports>/<sweep name>/. What it simulates and the train/eval logs stay in the sweep's job folder,
    <groundtruth>/<dataset>-<sweep name>/, where a rerun finds the finished runs."""
    sw = cfg.report.sweep
    paths = Paths.from_config(cfg.paths)
    store = Store(cfg.dataset.store)
    specs, base = sweep_scenes(cfg, store)
    starts = {s.scene_id: stride_frames(s.num_frames, sw.init_stride) for s in specs}
    reference = {**base, **OmegaConf.to_container(sw.reference, resolve=True)}
    jobs = paths.groundtruth / safe_name(f"{store.manifest_path}: dataset", f"{store.manifest()['dataset']}-{sw.name}",
                                         StoreError)
    settings = {label: {**base, **OmegaConf.to_container(changes, resolve=True)}
                for label, changes in sw.solver.items()}
    for solver in settings.values():
        SolverConfig(**solver)  # the merged setting is checked as any solver config is, before any simulation
    # the sweep's own train/eval runs go to an MLflow experiment of their own, apart from Table 1/2's
    shared = [*shared_overrides(), f"tracking.experiment={cfg.tracking.experiment}-{sw.name}"]
    check_learned_points(cfg, shared, reference_path(store))
    ref_store, refs = reference_store(cfg, store, specs, reference, jobs, starts)
    points = floor_points(reference, specs, jobs, refs, starts, sw)
    for label, solver in tqdm(settings.items(), desc="DFSPH settings", unit="setting"):
        points.append(dfsph_point(label, solver, specs, jobs, refs, starts, sw))
    for label, overrides in tqdm(sw.learned.items(), desc="learned models", unit="model"):
        points.append(learned_point(cfg, label, list(overrides), shared, ref_store, jobs / "logs"))
    for p in points:
        print(f"  {p['kind']:8s} {p['label']:28s} {p.get('status')}")
        if p.get("trained_on"):
            print(f"    {held_out_warning(p['trained_on'], p['label'])}")
        if p.get("status") == "ok" and p.get("time_ms") is not None:
            tr.log_metrics({f"{p['kind']}.{p['label']}.time_ms": p["time_ms"],
                            f"{p['kind']}.{p['label']}.n2_mm": p["errors"]["n2_mm"]["mean"]})
    manifest = store.manifest()["scenes"]
    result = {"sweep": sw.name, "scenes": [s.scene_id for s in specs], "store": str(store.path),
              "particles": [manifest[s.scene_id]["particles"] for s in specs], "reference": reference,
              "init_stride": sw.init_stride, "horizons": list(sw.horizons), "starts": starts,
              "reference_store": str(ref_store.path), "machine": machine(), "points": points}
    atomic_write_text(out / "points.json", json.dumps(result, indent=1))
    if sw.effects:
        rows = effect_costs.effect_costs(specs[0], base, jobs / "effects")
        atomic_write_text(out / "effects.json", json.dumps({**machine(), "scene": specs[0].scene_id, "rows": rows},
                                                           indent=1))
    if sw.scaling:
        atomic_write_text(out / "scaling.json", json.dumps(scaling.measure(sw.scaling, base, specs[0], jobs / "scaling"),
                                                           indent=1))
    return out


def render(out: Path) -> dict[str, str]:
    """{file name: text} of a finished sweep, and its plots written beside points.json."""
    rebuild = f"rerun `lfcc report +sweep=...` with this sweep ({out.name}): it measures what is missing again"
    result = read_json(out / "points.json", rebuild)
    points = result["points"]
    particles = ", ".join(map(str, result.get("particles", [])))
    accuracy_cost.plot(points, out / "accuracy_cost.png",
                       f"{result['sweep']}: {len(result['scenes'])} test scene(s) of {Path(result['store']).name} "
                       f"({particles} fluid particles), restarts every {result['init_stride']}th frame")
    files = {"accuracy_cost.md": accuracy_cost.markdown(points, result["horizons"])}
    if (out / "effects.json").exists():
        files["effects.md"] = effect_costs.markdown(read_json(out / "effects.json", rebuild)["rows"])
    if (out / "scaling.json").exists():
        measured = read_json(out / "scaling.json", rebuild)
        scaling.plot(measured, out / "scaling.png")
        files["scaling.md"] = scaling.markdown(measured)
    return files

