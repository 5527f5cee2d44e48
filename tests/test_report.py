"""Reports: Table 1/2 render from stored eval runs, the Pareto front by hand, and the accuracy-cost sweep."""
import json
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


def test_pareto_front_by_hand():
    pts = [{"kind": "dfsph", "label": "a", "time_ms": 10.0, "error_mm": 1.0},
           {"kind": "learned", "label": "b", "time_ms": 1.0, "error_mm": 5.0},
           {"kind": "learned", "label": "c", "time_ms": 2.0, "error_mm": 6.0},  # slower and worse than b
           {"kind": "dfsph", "label": "d", "time_ms": 20.0, "error_mm": 1.0},  # as wrong as a, slower
           {"kind": "dfsph", "label": "e", "status": "failed: crash"}]
    front = {p["label"]: p["on_front"] for p in accuracy_cost.pareto(pts)}
    assert front == {"a": True, "b": True, "c": False, "d": False}
    table = accuracy_cost.markdown(pts)
    assert "| dfsph | e | – | – | – | – | – | failed: crash |" in table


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
    _, store = tiny_data
    root = tmp_path / "out"
    r = run_lfcc("report", "+sweep=smoke", *[a for a in TINY if a.startswith("dataset")],
                 f"dataset.store={store.path}", root=root, timeout=900)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-3000:]
    result = json.loads((root / "reports" / "smoke" / "points.json").read_text())
    points = {p["label"]: p for p in result["points"]}
    assert set(points) == {"tiny", "dataset", "loose"} and all(p["status"] == "ok" for p in points.values())
    assert all(p["time_ms"] > 0 and p["error_mm"] > 0 and p["error_f10_mm"] >= 0 for p in points.values())
    assert points["dataset"]["repeats"] == 2 and points["dataset"]["bitwise_repeatable"]  # single-threaded solver
    assert points["tiny"]["parameters"] < 100_000  # the sweep's own width, not the default's
    png = root / "reports" / "smoke" / "accuracy_cost.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    report = (root / "reports" / "report.md").read_text()
    assert "What accuracy costs in time" in report and "cost per effect" in report
    assert "Tables 1 and 2: no finished `lfcc eval` runs" in report  # the sweep's own evals are kept apart
    assert re.search(r"\| learned \| tiny \| [0-9.]+ \| [0-9.]+ \|", report)
    effects = json.loads((root / "reports" / "smoke" / "effects.json").read_text())["rows"]
    assert [r["status"] for r in effects] == ["ok"] * len(effects)
