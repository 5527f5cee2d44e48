"""Reports: Table 1/2 render from stored eval runs, the Pareto front by hand, and the accuracy-cost sweep."""
import json
import math
import re

import pytest

from conftest import TINY, run_lfcc
from pipeline.report import accuracy_cost, paper_tables


def fake_run(label, n1, n2, end1=0.1, end2=0.2, dataset="d-v1", split="test"):
    return {"run_id": label, "name": f"eval-{label}", "tags": {"lfcc.model": label, "lfcc.dataset": dataset,
            "lfcc.split": split, "lfcc.device": "cpu", "lfcc.threads": "2"},
            "metrics": {"n1_mm": n1, "n2_mm": n2, "end_n1_mm": end1, "end_n2_mm": end2, "inference_ms": 9.0,
                        "nns_ms": 1.5, "particles": 500}}


def test_tables_render_from_stored_runs_beside_the_paper():
    runs = [fake_run("ablation_no_window", 0.9, 2.5), fake_run("default", 0.6, 1.6),
            fake_run("default", 5.0, 9.0),  # an older run of the same model: not shown
            fake_run("pcnn", 0.8, 2.0, dataset="other-v1")]
    dataset, evals = paper_tables.latest_evals(runs, None, "test")
    assert dataset == "d-v1" and set(evals) == {"ablation_no_window", "default"}
    files = paper_tables.render(evals, dataset, "test")
    t1 = files["table1.md"].splitlines()
    assert "| Ours | default | 0.60 | 1.60 | 9.00 | 1.50 | 0.56 | 1.51 | 16.47 | 2.38 |" in t1
    assert "| PCNN Convs | not run | – | – | – | – | 0.67 | 1.87 | 319.17 | 2.78 |" in t1
    assert "| Ours w/o window | ablation_no_window | 0.90 | 2.50 | 0.10 | 0.20 | 0.77 | 2.21 | 0.30 | 0.89 |" \
        in files["table2.md"]
    tex = files["table2.tex"]
    assert r"\begin{tabular}{lrrrrrrrrr}" in tex and r"ablation\_no\_window" in tex and "--" in tex


def _errors(n2, p10=None, p90=None):
    s = {"mean": n2, "std": 0.1, "p10": p10 if p10 is not None else n2, "p90": p90 if p90 is not None else n2,
         "count": 3, "nonfinite": 0}
    return {"n1_mm": s, "n2_mm": s}


def test_pareto_front_by_hand():
    pts = [{"kind": "dfsph", "label": "a", "time_ms": 10.0, "errors": _errors(1.0), "threads": 1},
           {"kind": "learned", "label": "b", "time_ms": 1.0, "errors": _errors(5.0), "iterations": 300},
           {"kind": "learned", "label": "c", "time_ms": 2.0, "errors": _errors(6.0), "iterations": 50000},  # worse than b
           {"kind": "dfsph", "label": "d", "time_ms": 20.0, "errors": _errors(1.0), "threads": 1},  # as wrong as a
           {"kind": "floor", "label": "f", "errors": _errors(1e-4, 1e-5, 2e-4), "threads": 1},  # untimed: no front
           {"kind": "dfsph", "label": "e", "status": "failed: crash"}]
    front = {p["label"]: p["on_front"] for p in accuracy_cost.pareto(pts)}
    assert front == {"a": True, "b": True, "c": False, "d": False}
    table = accuracy_cost.markdown(pts, [])
    assert "| dfsph | e | – | – | – | – | – | – | failed: crash |" in table
    assert "| learned | c | 50000 iterations | 2.00 | 6 ± 0.1 [6, 6] | 6 ± 0.1 [6, 6] | – | – |  |" in table
    assert "| floor | f | 1 thread(s) | – | 0.0001 ± 0.1 [1e-05, 0.0002] |" in table


@pytest.mark.slow
def test_lfcc_report_builds_tables_from_the_eval_runs(evaluated):
    root, _, _ = evaluated
    r = run_lfcc("report", root=root)
    assert r.returncode == 0, r.stderr[-3000:]
    metrics = json.loads((root / "eval" / "demo-v1" / "default" / "test" / "metrics.json").read_text())["summary"]
    row = f"| Ours | default | {metrics['n1_mm']:.2f} | {metrics['n2_mm']:.2f} |"
    report = (root / "reports" / "report.md").read_text()
    assert row in report and row in r.stdout and "Table 2" in report
    assert (root / "reports" / "table1.tex").read_text().count(r"\midrule") == 1


def test_lfcc_report_without_eval_runs_says_what_to_do(tmp_path):
    r = run_lfcc("report", root=tmp_path / "empty")
    assert r.returncode == 2 and "evaluate a model first" in r.stderr


@pytest.mark.slow
def test_smoke_sweep_measures_both_kinds_and_plots(tiny_data, tmp_path):
    """The smoke sweep end to end; its learned point's restart errors are those of the model's own steps from
    the same starts of the same reference scenes (what `lfcc eval` reports as n+1 / n+2)."""
    import numpy as np

    from pipeline.evaluate import protocol
    from pipeline.store.scene import load_scene
    from pipeline.model.checkpoint import trained_model
    from pipeline.store.zarr_store import Store

    _, store = tiny_data
    root = tmp_path / "out"
    r = run_lfcc("report", "+sweep=smoke", *[a for a in TINY if a.startswith("dataset")],
                 f"dataset.store={store.path}", root=root, timeout=1200)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-3000:]
    result = json.loads((root / "reports" / "smoke" / "points.json").read_text())
    points = {p["label"]: p for p in result["points"]}
    assert {"tiny", "dataset", "loose"} <= set(points) and all(p["status"] == "ok" for p in points.values())
    floor = points["reference restarted (frames + solver state)"]
    assert floor["kind"] == "floor" and floor["errors"]["n2_mm"]["mean"] < 1e-3
    for label in ("tiny", "dataset", "loose"):
        p = points[label]
        assert p["time_ms"] > 0 and p["time_range_ms"][0] <= p["time_ms"] <= p["time_range_ms"][1]
        assert set(p["errors"]) == {"n1_mm", "n2_mm", "h4_mm"} and p["errors"]["n2_mm"]["mean"] > 0
    scene = result["scenes"][0]
    assert result["starts"][scene] == protocol.stride_frames(11, 4) == [0, 4, 8]
    assert points["dataset"]["starts"] == points["tiny"]["starts"] == 3
    assert points["dataset"]["repeats"] == 2 and points["dataset"]["bitwise_repeatable"]  # single-threaded solver
    assert points["tiny"]["parameters"] < 100_000 and points["tiny"]["iterations"] == 2
    # the learned restart errors, recomputed here from the model and the reference store
    model = trained_model(next((root / "checkpoints").rglob("last.pt"))).net
    ref = load_scene(Store(result["reference_store"]), scene, "cpu")
    rows = protocol.two_step_errors(protocol.Stepper(model, ref, "cpu"), result["starts"][scene])
    assert points["tiny"]["errors"]["n1_mm"]["mean"] == pytest.approx(np.mean([r["n1_mm"] for r in rows]), rel=1e-5)
    assert points["tiny"]["errors"]["n2_mm"]["mean"] == pytest.approx(np.mean([r["n2_mm"] for r in rows]), rel=1e-5)
    metrics = json.loads(next((root / "eval").rglob("metrics.json")).read_text())["summary"]
    assert metrics["n2_mm"] == pytest.approx(points["tiny"]["errors"]["n2_mm"]["mean"])
    for png in ("accuracy_cost.png", "scaling.png"):
        assert (root / "reports" / "smoke" / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    measured = json.loads((root / "reports" / "smoke" / "scaling.json").read_text())
    assert len(measured["series"]) >= 2 and all(math.isfinite(s["exponent"]) for s in measured["series"].values())
    report = (root / "reports" / "report.md").read_text()
    assert "What accuracy costs in time" in report and "cost per effect" in report and "grows with particles" in report
    assert "Tables 1 and 2: no finished `lfcc eval` runs" in report  # the sweep's own evals are kept apart
    assert re.search(r"\| learned \| tiny \| 2 iterations \| [0-9.]+ \[", report)
    effects = json.loads((root / "reports" / "smoke" / "effects.json").read_text())["rows"]
    assert [r["status"] for r in effects] == ["ok"] * len(effects)


def suite_file(root, model, cases, max_frames=200, guard=False):
    """A stability.json as `lfcc rollout +suite=stability` writes it, with only what the report reads."""
    folder = root / "rollouts" / model / ("stability-boundary_guard" if guard else "stability")
    folder.mkdir(parents=True)
    (folder / "stability.md").write_text(f"## Stability suite: {model}\n")
    (folder / "stability.json").write_text(json.dumps({
        "suite": "stability", "model": model, "title": model, "max_frames": max_frames,
        "guards": {"max_speed": None, "boundary_guard": guard}, "cases": cases}))


def case(scene, simulator="learned", failures=(), **figures):
    return {"scene": scene, "simulator": simulator, "status": "fail" if failures else "pass", "ms_per_frame": 10.0,
            "failures": [{"check": f} for f in failures], **figures}


def test_stability_suites_of_two_models_run_alike_are_put_side_by_side(tmp_path):
    from pipeline.report import stage
    from conftest import composed

    leak = {"left_total": 0.832, "leaving_frame": {"value": 0.83, "frame": 47}}
    suite_file(tmp_path, "model-a", [case("drop", failures=["left_total", "leaving_frame"], **leak),
                                     case("pair"), case("drop", simulator="groundtruth")])
    suite_file(tmp_path, "model-b", [case("drop", failures=["energy_growth"],
                                          energy_growth={"value": 0.24, "frame": 50}), case("pair")])
    suite_file(tmp_path, "model-c", [case("drop")], max_frames=None)  # run otherwise: not beside them
    text, _, _ = stage.build(composed("report", f"paths.root={tmp_path}", "tracking=off"))
    table = text.split("## Stability suite stability side by side (at most 200 frames a scene; no guards)")[1]
    assert "| scene | model-a | model-b |" in table
    assert "| drop | **fail**: 83.2 % left; 83.0 % out (f47) | **fail**: energy +24 % (f50) |" in table
    assert "| pair | pass | pass |" in table and "| **passed** | **1 of 2** | **1 of 2** |" in table
    assert "model-c" not in table and text.count("side by side") == 1
