"""Error against time per frame: the Pareto front, one table and one plot.

A point is {kind: learned | dfsph | floor, label, time_ms, errors: {n1_mm, n2_mm, h5_mm, ...: spread}, ...};
its error is the restart error at n+2 (ERROR_KEY). A point is on the front when no other point is at
most as slow and at most as wrong, and better in one. Floor points (the reference against itself)
have no time: they are the band no simulator can go below.
"""
from __future__ import annotations

import math
from pathlib import Path

from pipeline import tables
from pipeline.paths import atomic_file

ERROR_KEY = "n2_mm"  # the paper's n+2: the plotted error


def error(p: dict, key: str = ERROR_KEY) -> float | None:
    value = (p.get("errors") or {}).get(key, {}).get("mean")
    return value if isinstance(value, (int, float)) and math.isfinite(value) else None


def _finite(p: dict) -> bool:
    return isinstance(p.get("time_ms"), (int, float)) and math.isfinite(p["time_ms"]) and error(p) is not None


def pareto(points: list[dict]) -> list[dict]:
    """The timed points with a measured error, each with on_front set, sorted by time."""
    valid = sorted((dict(p) for p in points if p.get("kind") != "floor" and _finite(p)),
                   key=lambda p: (p["time_ms"], error(p)))
    for p in valid:
        p["on_front"] = not any(q["time_ms"] <= p["time_ms"] and error(q) <= error(p)
                                and (q["time_ms"] < p["time_ms"] or error(q) < error(p)) for q in valid)
    return valid


def _g(value: float) -> str:
    """Three significant figures: the floor rows are 1e-4 mm, the others up to metres."""
    return f"{value:.3g}"


def _with_spread(p: dict, key: str) -> str:
    s = (p.get("errors") or {}).get(key)
    if not s or s["count"] == 0:
        return "–"
    return f"{_g(s['mean'])} ± {_g(s['std'])} [{_g(s['p10'])}, {_g(s['p90'])}]"


def _time(p: dict) -> str:
    if not isinstance(p.get("time_ms"), (int, float)):
        return "–"
    lo, hi = p.get("time_range_ms") or (None, None)
    return tables.fmt(p["time_ms"]) + (f" [{tables.fmt(lo)}, {tables.fmt(hi)}]" if lo is not None else "")


def _budget(p: dict) -> str:
    if p["kind"] == "learned":
        return f"{p['iterations']} iterations" if p.get("iterations") is not None else "?"
    return f"{p.get('threads')} thread(s)"


def markdown(points: list[dict], horizons: list[int]) -> str:
    """One row per point: time (median [range]), restart errors (mean ± std [10 %, 90 %]) and the
    whole-sequence mean, which past ~25 frames measures chaos rather than accuracy."""
    keys = ["n1_mm", "n2_mm", *(f"h{h}_mm" for h in sorted(set(horizons)) if h > 2)]
    front = pareto(points)
    floors = [p for p in points if p.get("kind") == "floor"]
    failed = [p for p in points if p.get("kind") != "floor" and not _finite(p)]
    names = {"n1_mm": "n+1 (mm)", "n2_mm": "n+2 (mm)", **{f"h{h}_mm": f"n+{h} (mm)" for h in horizons}}
    header = ["kind", "setting", "budget", "time per frame (ms)", *(names[k] for k in keys), "starts",
              "whole-sequence mean (mm, chaos-dominated)", "Pareto front"]
    rows = [[p["kind"], p["label"], _budget(p), _time(p), *(_with_spread(p, k) for k in keys), p.get("starts"),
             p.get("sequence_mean_mm"), "yes" if p.get("on_front") else ""] for p in [*floors, *front]]
    rows += [[p["kind"], p["label"], p.get("threads"), None, *[None] * len(keys), None, None,
              p.get("status", "failed")] for p in failed]
    return tables.markdown(header, rows)


def plot(points: list[dict], path: Path, title: str) -> Path:
    """A log-log scatter of the n+2 restart error against time per frame: 10-90 % error bars, time ranges,
    the front as a step line and the noise floor (the reference against itself) as a band."""
    import matplotlib
    import matplotlib.ticker

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    front = pareto(points)
    fig, ax = plt.subplots(figsize=(8, 5.5), dpi=120)
    floors = [s for p in points if p.get("kind") == "floor" and p.get("solver_state")
              and (s := (p.get("errors") or {}).get(ERROR_KEY)) and s["count"]]
    if floors:
        low = max(min(s["p10"] for s in floors), 1e-6)
        ax.axhspan(low, max(s["p90"] for s in floors), color="grey", alpha=0.25,
                   label="noise floor: the reference restarted from its own state (10-90 %)")
    for p in points:
        if p.get("kind") == "floor" and not p.get("solver_state") and error(p):
            ax.axhline(error(p), color="grey", ls=":", lw=1, label=f"{p['label']}: {error(p):.3g} mm")
    for kind, marker, colour in (("learned", "o", "tab:blue"), ("dfsph", "s", "tab:orange")):
        sel = [p for p in front if p["kind"] == kind]
        if not sel:
            continue
        x = [p["time_ms"] for p in sel]
        y = [error(p) for p in sel]
        yerr = [[max(0.0, error(p) - p["errors"][ERROR_KEY]["p10"]) for p in sel],
                [max(0.0, p["errors"][ERROR_KEY]["p90"] - error(p)) for p in sel]]
        xerr = [[p["time_ms"] - (p.get("time_range_ms") or [p["time_ms"]] * 2)[0] for p in sel],
                [(p.get("time_range_ms") or [p["time_ms"]] * 2)[1] - p["time_ms"] for p in sel]]
        ax.errorbar(x, y, yerr=yerr, xerr=xerr, fmt="none", ecolor=colour, alpha=0.6, lw=1, zorder=2)
        ax.scatter(x, y, marker=marker, color=colour, s=40, linewidths=1.5, zorder=3,
                   edgecolors=["black" if p["on_front"] else colour for p in sel],
                   label="learned model" if kind == "learned" else "DFSPH setting (1 thread unless named)")
        for k, p in enumerate(sel):  # staggered, so that points at the same place stay legible
            ax.annotate(p["label"], (p["time_ms"], error(p)), textcoords="offset points",
                        xytext=(4, 3 - 9 * (k % 3)), fontsize=7)
    on = [p for p in front if p["on_front"]]
    if on:
        ax.step([p["time_ms"] for p in on], [error(p) for p in on], where="post", color="black", lw=1,
                ls="--", label="Pareto front (black edge)", zorder=2)
    ax.set_xscale("log")
    ax.set_yscale("log")
    plain = matplotlib.ticker.FuncFormatter(lambda v, _: f"{v:g}")
    ax.xaxis.set_major_formatter(plain)
    ax.set_xlabel("wall time per 50 Hz frame (ms; median and range over repeats)")
    ax.set_ylabel("n+2 restart error vs the reference (mm; mean, 10-90 %)")
    ax.set_title(title, fontsize=8)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return save(fig, path)


def save(fig, path: Path) -> Path:
    """Write a figure atomically and close it."""
    import matplotlib.pyplot as plt

    with atomic_file(path) as tmp:
        fig.savefig(tmp)
    plt.close(fig)
    return path
