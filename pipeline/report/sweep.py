"""`lfcc report +sweep=...`: measure error against time per frame for learned models and DFSPH settings.

All points are compared with one tight-tolerance DFSPH run of the same test scenes
(report.sweep.reference), kept as a store of its own (<dataset>-reference):
- a DFSPH setting re-simulates each scene; error = mean particle distance to the
  reference over all frames, cost = solver wall time per frame (boundary map excluded);
- a learned model is trained (`lfcc train`) and evaluated (`lfcc eval`) on the reference
  store, each a run of its own; error = its rollout's mean distance over all frames,
  cost = inference time per frame.
Every simulation and training resumes: a rerun redoes only what is missing.
"""
from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import asdict
from pathlib import Path

import numpy as np
from omegaconf import OmegaConf
from tqdm import tqdm

from pipeline.bench import groundtruth as effect_bench
from pipeline.bench.timing import machine
from pipeline.config import SolverConfig
from pipeline.groundtruth.stage import finished, job_key, run_worker
from pipeline.paths import Paths, atomic_write_text, model_dir, safe_name
from pipeline.report import accuracy_cost
from pipeline.scenes.spec import SceneSpec
from pipeline.store.stage import write_job
from pipeline.store.zarr_store import Store, StoreError

LFCC = [sys.executable, "-m", "pipeline.cli"]
SHARED_GROUPS = ("dataset", "paths", "tracking", "scene")  # the report's overrides its train/eval runs share
HORIZON = 10  # the short-horizon error column: frame 10 (0.2 s), before a splash turns chaotic


def shared_overrides() -> list[str]:
    """The report's own command-line overrides of the data set, paths and tracking, for its child runs."""
    from hydra.core.hydra_config import HydraConfig

    try:
        hc = HydraConfig.get()
    except ValueError:  # not under a Hydra app: the defaults
        return []
    keep = [o for o in hc.overrides.task if o.lstrip("+~").split("=")[0].split(".")[0] in SHARED_GROUPS]
    chosen = [] if any(o.startswith("dataset=") for o in keep) else [f"dataset={hc.runtime.choices['dataset']}"]
    return [*chosen, *keep]


def simulate(job: Path, spec: SceneSpec, solver: dict) -> dict:
    """One scene under one solver setting, reusing a finished run with the same spec and settings."""
    key = job_key(spec, solver)
    done = finished(job, key)
    if done:
        return done
    job.mkdir(parents=True, exist_ok=True)
    bar = tqdm(total=spec.num_frames, desc=f"{job.parent.name}/{spec.scene_id}", unit="frame", leave=False)
    try:
        return run_worker(job, spec, solver, key, solver["timeout_s"], bar)
    finally:
        bar.close()


def frame_errors_mm(positions: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Mean particle distance between two runs of one scene [F, N, 3] at frames 1, 2, ... (mm)."""
    return np.linalg.norm(positions[1:].astype(np.float64) - reference[1:], axis=-1).mean(axis=1) * 1000


def _ms_per_frame(result: dict) -> float:
    return 1000 * result["stepping_s"] / max(1, result["frames"] - 2)


def dfsph_point(label: str, solver: dict, specs: list[SceneSpec], jobs: Path, refs: dict[str, Path],
                repeats: int) -> dict:
    """Each scene simulated `repeats` times: errors from the first run, time the median over runs."""
    point = {"kind": "dfsph", "label": label, "threads": solver["threads"], "solver": solver}
    errors, f10, times, same = [], [], [], True
    for spec in specs:
        runs = [jobs / label / spec.scene_id / f"run{r}" for r in range(repeats)]
        results = [simulate(job, spec, solver) for job in runs]
        failed = [r for r in results if r["status"] != "ok"]
        if failed:
            return point | {"status": f"failed: {failed[0]['error']}"}
        first = np.load(runs[0] / "positions.npy")
        per_frame = frame_errors_mm(first, np.load(refs[spec.scene_id] / "positions.npy"))
        errors.append(per_frame.mean())
        f10.append(per_frame[min(HORIZON, len(per_frame)) - 1])
        times.append(float(np.median([_ms_per_frame(r) for r in results])))
        same = same and all(np.array_equal(first, np.load(job / "positions.npy")) for job in runs[1:])
    return point | {"status": "ok", "error_mm": float(np.mean(errors)), "error_f10_mm": float(np.mean(f10)),
                    "time_ms": float(np.mean(times)), "repeats": repeats, "bitwise_repeatable": same}


def _lfcc(args: list[str], log: Path) -> int:
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "w") as f:
        return subprocess.run([*LFCC, *args], stdout=f, stderr=subprocess.STDOUT).returncode


def learned_point(cfg, label: str, overrides: list[str], shared: list[str], ref_store: Store, logs: Path) -> dict:
    sw = cfg.report.sweep
    name = f"{sw.name}-{label}"
    point = {"kind": "learned", "label": label}
    code = _lfcc(["train", *shared, *sw.train_overrides, *overrides, f"tracking.run_name={name}"],
                 logs / f"{label}-train.log")
    if code != 0:
        return point | {"status": f"lfcc train exited {code} (log: {logs / f'{label}-train.log'})"}
    checkpoint = model_dir(cfg, name) / "last.pt"
    code = _lfcc(["eval", *shared, *overrides, f"tracking.run_name={name}", f"eval.checkpoint={checkpoint}",
                  f"dataset.store={ref_store.path}", f"eval.split={cfg.report.split}",
                  f"eval.max_scenes={sw.max_scenes}"], logs / f"{label}-eval.log")
    if code != 0:
        return point | {"status": f"lfcc eval exited {code} (log: {logs / f'{label}-eval.log'})"}
    result = json.loads((Paths.from_config(cfg.paths).eval / ref_store.label / name / cfg.report.split
                         / "metrics.json").read_text())
    s, meta = result["summary"], result["meta"]
    return point | {"status": "ok", "time_ms": s["inference_ms"], "error_mm": s["rollout_mean_mm"],
                    "error_f10_mm": s.get(f"h{HORIZON}_error_mm"),
                    "n1_mm": s["n1_mm"], "n2_mm": s["n2_mm"], "nns_ms": s["nns_ms"], "threads": meta["threads"],
                    "device": meta["device"], "parameters": meta["parameters"]}


def reference_store(cfg, store: Store, specs: list[SceneSpec], solver: dict, jobs: Path) -> tuple[Store, dict]:
    """The reference runs of the sweep's scenes as a store of their own, and each scene's job folder."""
    m = store.manifest()
    ref = Store(store.path.with_name(f"{m['dataset']}-v{m['dataset_version']}-reference.zarr"))
    refs = {}
    with ref.writing():
        ref.create(f"{m['dataset']}-reference", m["dataset_version"])
        for spec in specs:
            job = jobs / "reference" / spec.scene_id
            result = simulate(job, spec, solver)
            if result["status"] != "ok":
                raise RuntimeError(f"the reference run of {spec.scene_id} failed: {result['error']} "
                                   f"(log: {result.get('log')}); loosen report.sweep.reference")
            entry = ref.manifest()["scenes"].get(spec.scene_id, {})
            if not (ref.is_complete(spec.scene_id) and entry.get("job_key") == result["job_key"]):
                write_job(ref, spec, job, result, cfg.dataset.frames_per_chunk)
            refs[spec.scene_id] = job
    return ref, refs


def sweep_scenes(cfg, store: Store) -> tuple[list[SceneSpec], dict]:
    """The sweep's scenes (the first report.sweep.max_scenes of the split) and the data set's solver settings."""
    scene_ids = store.scenes(cfg.report.split)[:cfg.report.sweep.max_scenes]
    if not scene_ids:
        raise ValueError(f"{store.path} has no complete {cfg.report.split} scenes: build it with `lfcc data`")
    specs = [SceneSpec.from_dict(store.open_scene(s).attrs["spec"]) for s in scene_ids]
    # settings added since the store was built (the blow-up thresholds) take today's defaults
    return specs, {**asdict(SolverConfig()), **store.open_scene(scene_ids[0]).attrs["solver"]}


def run_sweep(cfg, tr) -> Path:
    """Measure every point; writes <reports>/<sweep name>/points.json (and effects.json)."""
    sw = cfg.report.sweep
    paths = Paths.from_config(cfg.paths)
    out = paths.reports / sw.name
    store = Store(cfg.dataset.store)
    specs, base = sweep_scenes(cfg, store)
    reference = {**base, **OmegaConf.to_container(sw.reference, resolve=True)}
    jobs = paths.groundtruth / safe_name(f"{store.manifest_path}: dataset", f"{store.manifest()['dataset']}-{sw.name}",
                                         StoreError)
    ref_store, refs = reference_store(cfg, store, specs, reference, jobs)
    points = []
    for label, changes in tqdm(sw.solver.items(), desc="DFSPH settings", unit="setting"):
        solver = {**base, **OmegaConf.to_container(changes, resolve=True)}
        SolverConfig(**solver)  # the merged setting is checked as any solver config is
        points.append(dfsph_point(label, solver, specs, jobs, refs, sw.repeats))
    # the sweep's own train/eval runs go to an MLflow experiment of their own, apart from Table 1/2's
    shared = [*shared_overrides(), f"tracking.experiment={cfg.tracking.experiment}-{sw.name}"]
    for label, overrides in tqdm(sw.learned.items(), desc="learned models", unit="model"):
        points.append(learned_point(cfg, label, list(overrides), shared, ref_store, out / "logs"))
    for p in points:
        print(f"  {p['kind']:8s} {p['label']:28s} {p.get('status')}")
        if p.get("status") == "ok":
            tr.log_metrics({f"{p['kind']}.{p['label']}.time_ms": p["time_ms"],
                            f"{p['kind']}.{p['label']}.error_mm": p["error_mm"]})
    manifest = store.manifest()["scenes"]
    result = {"sweep": sw.name, "scenes": [s.scene_id for s in specs], "store": str(store.path),
              "particles": [manifest[s.scene_id]["particles"] for s in specs], "reference": reference,
              "reference_store": str(ref_store.path), "machine": machine(), "points": points}
    atomic_write_text(out / "points.json", json.dumps(result, indent=1))
    if sw.effects:
        rows = effect_bench.effect_costs(specs[0], base, out / "effects")
        atomic_write_text(out / "effects.json", json.dumps({**machine(), "scene": specs[0].scene_id, "rows": rows},
                                                           indent=1))
    return out


def render(out: Path) -> dict[str, str]:
    """{file name: text} of a finished sweep, and its plot written beside points.json."""
    result = json.loads((out / "points.json").read_text())
    points = result["points"]
    particles = ", ".join(map(str, result.get("particles", [])))
    accuracy_cost.plot(points, out / "accuracy_cost.png",
                       f"{result['sweep']}: {len(result['scenes'])} test scene(s) of {Path(result['store']).name} "
                       f"({particles} fluid particles)")
    files = {"accuracy_cost.md": accuracy_cost.markdown(points)}
    if (out / "effects.json").exists():
        files["effects.md"] = effect_bench.markdown(json.loads((out / "effects.json").read_text())["rows"])
    return files
