"""Tables 1 and 2 in the paper's layout: our evaluated runs beside the paper's own numbers.

Our rows come from the newest finished `lfcc eval` run of each model (MLflow) on one
data set and split. Paper numbers: Table 1 "Our data" and Table 2 of Ummenhofer et al.
(2020), measured on an RTX 2080Ti (reference-notes §6).
"""
from __future__ import annotations

from pipeline import tables

# method -> (n+1 mm, n+2 mm, inference ms, NNS ms)
PAPER_TABLE1 = {"DPI-Nets": (26.19, 51.77, 305.55, 171.22), "SPNets Convs": (None, None, 784.35, 10.19),
                "PCNN Convs": (0.67, 1.87, 319.17, 2.78), "Ours": (0.56, 1.51, 16.47, 2.38)}
# method -> (n+1, n+2, sequence end n+1, sequence end n+2), mm
PAPER_TABLE2 = {"Ours": (0.67, 1.87, 0.25, 0.74), "Ours w/o interpolation": (0.79, 2.24, 0.30, 0.89),
                "Ours w/o window": (0.77, 2.21, 0.30, 0.89), "Ours w/naive loss": (0.69, 1.86, 0.27, 0.77)}
# our model label (the training run's name) -> the paper's method
PAPER_METHOD = {"default": "Ours", "paper": "Ours", "demo": "Ours", "pcnn": "PCNN Convs",
                "ablation_no_interpolation": "Ours w/o interpolation", "ablation_no_window": "Ours w/o window",
                "ablation_naive_loss": "Ours w/naive loss"}


def latest_evals(runs: list[dict], dataset: str | None, split: str) -> tuple[str | None, dict[str, dict]]:
    """(the data set, {model label: its newest eval run}); dataset None: that of the newest run."""
    runs = [r for r in runs if r["tags"].get("lfcc.split") == split]
    if dataset is None and runs:
        dataset = runs[0]["tags"].get("lfcc.dataset")
    chosen: dict[str, dict] = {}
    for r in runs:  # newest first
        if r["tags"].get("lfcc.dataset") == dataset:
            chosen.setdefault(r["tags"].get("lfcc.model", r["name"]), r)
    return dataset, chosen


def _rows(evals: dict[str, dict], paper: dict, ours: tuple[str, ...]) -> list[list]:
    """The paper's methods in its order (ours beside each, or 'not run'), then models it has no row for."""
    rows = []
    for method, numbers in paper.items():
        labels = [label for label in evals if PAPER_METHOD.get(label) == method] or [None]
        for label in labels:
            m = evals[label]["metrics"] if label else {}
            rows.append([method, label or "not run", *(m.get(k) for k in ours), *numbers])
    for label, r in evals.items():  # models the paper has no row for (a sweep's widths, radii, ...)
        if label not in PAPER_METHOD:
            rows.append(["–", label, *(r["metrics"].get(k) for k in ours), *([None] * len(ours))])
    return rows


def baseline_row(evals: dict[str, dict], ours: tuple[str, ...]) -> list:
    """Gravity only (no network), on the same frames: what every model must beat."""
    m = next(iter(evals.values()))["metrics"]
    return ["Gravity only (no network)", "–", *(m.get(f"baseline_{k}") for k in ours), *([None] * len(ours))]


def table1(evals: dict[str, dict]) -> tuple[list[str], list[list]]:
    headers = ["method", "our model", "n+1 (mm)", "n+2 (mm)", "inference (ms)", "NNS (ms)", "paper n+1",
               "paper n+2", "paper inference (ms)", "paper NNS (ms)"]
    ours = ("n1_mm", "n2_mm", "inference_ms", "nns_ms")
    return headers, [*_rows(evals, PAPER_TABLE1, ours), baseline_row(evals, ours)]


def table2(evals: dict[str, dict]) -> tuple[list[str], list[list]]:
    headers = ["method", "our model", "n+1 (mm)", "n+2 (mm)", "seq. end n+1 (mm)", "seq. end n+2 (mm)",
               "paper n+1", "paper n+2", "paper seq. end n+1", "paper seq. end n+2"]
    ours = ("n1_mm", "n2_mm", "end_n1_mm", "end_n2_mm")
    return headers, [*_rows(evals, PAPER_TABLE2, ours), baseline_row(evals, ours)]


def hardware_note(evals: dict[str, dict]) -> str:
    parts = sorted({f"{r['tags'].get('lfcc.device', '?')}, {r['tags'].get('lfcc.threads', '?')} threads"
                    for r in evals.values()})
    particles = [r["metrics"]["particles"] for r in evals.values() if "particles" in r["metrics"]]
    mean = f", {sum(particles) / len(particles):.0f} fluid particles per frame on average" if particles else ""
    return f"Our timings: {'; '.join(parts)}{mean} (median of repeats). Paper: NVIDIA RTX 2080Ti."


FILES = ("table1.md", "table2.md", "table1.tex", "table2.tex")  # the files render returns


def render(evals: dict[str, dict], dataset: str, split: str) -> dict[str, str]:
    """{file name: text}: table1/table2 as .md and .tex."""
    h1, r1 = table1(evals)
    h2, r2 = table2(evals)
    where = f"{dataset}, {split} split"
    return {"table1.md": tables.markdown(h1, r1), "table2.md": tables.markdown(h2, r2),
            "table1.tex": tables.latex(h1, r1, f"Accuracy and runtime ({where}); paper numbers beside ours.",
                                       "tab:lfcc-table1"),
            "table2.tex": tables.latex(h2, r2, f"Ablation study ({where}); paper numbers beside ours.",
                                       "tab:lfcc-table2")}
