"""Time-to-accuracy of training recipes (docs/training.md): each run's validation curve against core-hours
(its curve.csv) and its `lfcc eval` scores on the test split, beside reference models scored the same way.

    python -m pipeline.report.training ROOT DATASET-vN OUT_DIR RUN [RUN ...] [--reference LABEL ...]

ROOT is the output root (`paths.root`), DATASET-vN the store's label, RUN the training runs' names
(tracking.run_name) and LABEL the eval folders of models evaluated but not trained there (the published
weights: published-reference-weights). Writes OUT_DIR/study.md (the table) and OUT_DIR/study.png (the plot).
"""
from __future__ import annotations

import argparse
import csv
from pathlib import Path

from omegaconf import OmegaConf

from pipeline import tables
from pipeline.errors import UserInputError
from pipeline.model.checkpoint import load_checkpoint
from pipeline.paths import atomic_file, atomic_write_text, read_json

HEADERS = ["recipe", "batch", "lr", "schedule", "iterations", "samples", "core-hours", "load (min-max)",
           "valid n+1 (mm)", "test n+1 (mm)", "test n+2 (mm)", "test gravity n+1 / n+2 (mm)"]


def curve(root: Path, dataset: str, run: str) -> list[dict]:
    path = root / "checkpoints" / dataset / run / "curve.csv"
    if not path.is_file():
        raise UserInputError(f"{path}: no curve: train the run with a valid split (`lfcc train ... "
                             f"tracking.run_name={run}`)")
    with open(path, newline="") as f:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]


def scores(root: Path, dataset: str, label: str) -> dict:
    path = root / "eval" / dataset / label / "test" / "metrics.json"
    if not path.is_file():
        raise UserInputError(f"{path}: not evaluated: run `lfcc eval` on the model first")
    return read_json(path, f"rerun `lfcc eval` on the model ({label}) to write it again")


def recipe(root: Path, dataset: str, run: str) -> dict:
    """The run's train keys, from the config its checkpoint was trained with."""
    state = load_checkpoint(root / "checkpoints" / dataset / run / "last.pt")
    return OmegaConf.to_container(OmegaConf.create(state["config"]))["train"]


def rows(root: Path, dataset: str, runs: list[str], references: list[str]) -> list[list]:
    out = []
    for run in runs:
        points, score, t = curve(root, dataset, run), scores(root, dataset, run), recipe(root, dataset, run)
        s, last = score["summary"], points[-1]
        loads = [p["load1"] for p in points]
        out.append([run, t.get("batch_size"), f"{t.get('lr'):g}", t.get("lr_schedule"), int(last["iteration"]),
                    int(last["samples"]), last["core_hours"], f"{min(loads):.1f}-{max(loads):.1f}",
                    last["valid_n1_mm"], s["n1_mm"], s["n2_mm"],
                    f"{tables.fmt(s['baseline_n1_mm'])} / {tables.fmt(s['baseline_n2_mm'])}"])
    for label in references:
        s = scores(root, dataset, label)["summary"]
        out.append([label, *[None] * 8, s["n1_mm"], s["n2_mm"],
                    f"{tables.fmt(s['baseline_n1_mm'])} / {tables.fmt(s['baseline_n2_mm'])}"])
    return out


def plot(root: Path, dataset: str, runs: list[str], references: list[str], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for run in runs:
        points = curve(root, dataset, run)
        ax.plot([p["core_hours"] for p in points], [p["valid_n1_mm"] for p in points], marker="o", ms=3, label=run)
    for label in references:
        ax.axhline(scores(root, dataset, label)["summary"]["n1_mm"], ls="--", lw=1, color="k",
                   label=f"{label} (test)")
    gravity = scores(root, dataset, runs[0])["summary"]["baseline_n1_mm"]
    ax.axhline(gravity, ls=":", lw=1, color="grey", label="gravity only (test)")
    ax.set(xlabel="core-hours (wall time x cores)", ylabel="validation n+1 error (mm)", yscale="log",
           title=f"Time to accuracy on {dataset}")
    ax.legend(fontsize=7)
    fig.tight_layout()
    with atomic_file(out) as tmp:
        fig.savefig(tmp, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("root", type=Path)
    p.add_argument("dataset")
    p.add_argument("out", type=Path)
    p.add_argument("runs", nargs="+")
    p.add_argument("--reference", action="append", default=[])
    a = p.parse_args(argv)
    table = tables.markdown(HEADERS, rows(a.root, a.dataset, a.runs, a.reference))
    atomic_write_text(a.out / "study.md", table + "\n")
    plot(a.root, a.dataset, a.runs, a.reference, a.out / "study.png")
    print(table)


if __name__ == "__main__":
    main()
