"""`lfcc report`: Table 1 / Table 2 from the evaluated runs in MLflow (Markdown and LaTeX), the
accuracy-cost table and plot of a sweep (`+sweep=accuracy_cost` runs it first), the stability
suites' tables (`lfcc rollout +suite=...`; side by side for models whose suites ran alike) and
Table 3 of each `lfcc estimate` run, under <reports>/ and as artifacts of the report's MLflow run.
"""
from __future__ import annotations

from pathlib import Path

from pipeline import locks, tracking
from pipeline.groundtruth import effect_costs
from pipeline.errors import UserInputError
from pipeline.paths import Paths, atomic_write_text, fresh_folder, read_json
from pipeline.report import paper_tables, suites, sweep


def finished(found) -> list[Path]:
    """The outputs of finished runs: none from the hidden `.<name>.new` folder of a run still writing, or killed."""
    return sorted(p for p in found if not p.parent.name.startswith("."))


def build(cfg) -> tuple[str, dict[str, str], list[Path]]:
    """(the printed report, {file name: text}, extra files such as plots)."""
    rcfg = cfg.report
    paths = Paths.from_config(cfg.paths)
    dataset, evals = paper_tables.latest_evals(tracking.find_runs(cfg, "eval"), rcfg.dataset, rcfg.split)
    sweeps = finished(paths.reports.glob("*/points.json"))  # every sweep run so far
    suite_tables = finished(paths.rollouts.glob("*/*/stability.md"))  # `lfcc rollout +suite=...`: <model>/<suite>/
    estimates = finished(paths.estimates.glob("*/*/table3.md"))  # `lfcc estimate`: <model>/<dataset>/
    missing = (f"no finished `lfcc eval` runs on {dataset or 'any data set'} ({rcfg.split} split) in "
               f"{tracking.tracking_uri(cfg.tracking, paths)}: evaluate a model first (`lfcc eval`), "
               f"or choose report.dataset=<name>-v<version>")
    if not (evals or sweeps or suite_tables or estimates):
        raise LookupError(missing)
    files, sections, extra = {}, [f"# lfcc report: {dataset or 'no evaluated data set'}, {rcfg.split} split"], []
    if evals:
        files = paper_tables.render(evals, dataset, rcfg.split)
        sections += ["", "## Table 1: accuracy and runtime", "", files["table1.md"], "",
                     paper_tables.hardware_note(evals), "",
                     "## Table 2: ablation study (sequence end: the last frames of each sequence)", "",
                     files["table2.md"]]
    else:
        sections += ["", f"Tables 1 and 2: {missing}."]
    for points in sweeps:
        sweep_dir, name = points.parent, points.parent.name
        rendered = sweep.render(sweep_dir)
        files |= {f"{name}/{k}": v for k, v in rendered.items()}
        extra.append(sweep_dir / "accuracy_cost.png")
        sections += ["", f"## What accuracy costs in time (sweep {name})", "",
                     "Error: the paper's restart protocol for every point: from the reference's frame n (every "
                     "init_stride-th frame) to n+1, n+2 and on to n+h, mean particle distance to a tight DFSPH "
                     "reference of the same test scenes, mean ± std [10 %, 90 %] over starts and scenes (DFSPH "
                     "settings restart from the reference's stored frame and solver state; floor rows: the "
                     "reference against itself). Time: wall time per 50 Hz frame, median [range] over repeats "
                     "(DFSPH: time stepping of free runs; learned: one inference step). The whole-sequence mean "
                     "of a free run is chaos-dominated past ~25 frames: a secondary column only.", "",
                     rendered["accuracy_cost.md"], "", f"Plot: {sweep_dir / 'accuracy_cost.png'}"]
        if "scaling.md" in rendered:
            extra.append(sweep_dir / "scaling.png")
            sections += ["", f"## How cost grows with particles (sweep {name})", "", rendered["scaling.md"], "",
                         f"Plot: {sweep_dir / 'scaling.png'}"]
        if "effects.md" in rendered:
            sections += ["", f"## Ground truth: cost per effect (sweep {name})", "", rendered["effects.md"]]
    for table in [*suite_tables, *estimates]:
        sections += ["", table.read_text().rstrip(), "", f"(from {table})"]
    for heading, table in suites.comparisons([t.with_name("stability.json") for t in suite_tables]):
        sections += ["", f"## {heading}", "", table]
    bench = paths.reports / "bench" / "groundtruth.json"  # `lfcc bench bench.target=groundtruth`
    if bench.exists():
        sections += ["", "## Ground truth: cost per effect (lfcc bench)", "",
                     effect_costs.markdown(read_json(bench, "rerun `lfcc bench bench.target=groundtruth`")["rows"])]
    return "\n".join(sections) + "\n", files, extra


def measure_sweep(cfg, tr, reports: Path) -> None:
    """The sweep measured into a fresh folder that replaces its last run's <reports>/<sweep>/ when it ends: a
    killed or shorter rerun never leaves the last run's files beside its points."""
    with fresh_folder(reports / cfg.report.sweep.name, reports) as out:
        try:
            sweep.run_sweep(cfg, tr, out)
        except (ValueError, RuntimeError) as err:
            raise UserInputError(f"sweep: {err}") from None


def write(reports: Path, text: str, files: dict[str, str]) -> None:
    """The tables, then report.md last. The last report's go first, so a report killed midway leaves no
    report.md (visibly incomplete) and never one run's Table 1 beside another's Table 2."""
    for name in {"report.md", *paper_tables.FILES, *files}:
        (reports / name).unlink(missing_ok=True)
    for name, body in files.items():
        atomic_write_text(reports / name, body + "\n")
    atomic_write_text(reports / "report.md", text)


def run(cfg) -> Path:
    paths = Paths.from_config(cfg.paths)
    with locks.exclusive(paths.reports, "reports folder"), tracking.stage_run(cfg, "report") as tr:
        if cfg.report.sweep:
            measure_sweep(cfg, tr, paths.reports)
        try:
            text, files, extra = build(cfg)
        except LookupError as err:
            raise UserInputError(str(err)) from None
        write(paths.reports, text, files)
        for f in [paths.reports / "report.md", *(paths.reports / n for n in files), *extra]:
            tr.log_artifact(f, "report")
    print(text)
    print(f"written: {paths.reports}/report.md" + "".join(f", {n}" for n in files) + "".join(f", {e}" for e in extra))
    return paths.reports / "report.md"
