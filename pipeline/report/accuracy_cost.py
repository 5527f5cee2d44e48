"""Error against time per frame: the Pareto front, one table and one plot.

A point is {kind: learned | dfsph, label, time_ms, error_mm, ...}; a point is on the
front when no other point is at most as slow and at most as wrong, and better in one.
"""
from __future__ import annotations

import math
from pathlib import Path

from pipeline import tables


def _finite(p: dict) -> bool:
    return all(isinstance(p.get(k), (int, float)) and math.isfinite(p[k]) for k in ("time_ms", "error_mm"))


def pareto(points: list[dict]) -> list[dict]:
    """The points with a measured time and error, each with on_front set, sorted by time."""
    valid = sorted((dict(p) for p in points if _finite(p)), key=lambda p: (p["time_ms"], p["error_mm"]))
    for p in valid:
        p["on_front"] = not any(q["time_ms"] <= p["time_ms"] and q["error_mm"] <= p["error_mm"]
                                and (q["time_ms"] < p["time_ms"] or q["error_mm"] < p["error_mm"]) for q in valid)
    return valid


def markdown(points: list[dict]) -> str:
    front = pareto(points)
    failed = [p for p in points if not _finite(p)]
    rows = [[p["kind"], p["label"], p["time_ms"], p["error_mm"], p.get("error_f10_mm"), p.get("n1_mm"),
             p.get("threads"), "yes" if p["on_front"] else ""] for p in front]
    rows += [[p["kind"], p["label"], None, None, None, None, p.get("threads"), p.get("status", "failed")]
             for p in failed]
    return tables.markdown(["kind", "setting", "time per frame (ms)", "error vs reference (mm)",
                            "error at frame 10 (mm)", "n+1 (mm)", "threads", "Pareto front"], rows)


def plot(points: list[dict], path: Path, title: str) -> Path:
    """A log-log scatter of error against time per frame, the front as a step line."""
    import matplotlib
    import matplotlib.ticker

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    front = pareto(points)
    fig, ax = plt.subplots(figsize=(7.5, 5), dpi=120)
    for kind, marker, colour in (("learned", "o", "tab:blue"), ("dfsph", "s", "tab:orange")):
        sel = [p for p in front if p["kind"] == kind]
        ax.scatter([p["time_ms"] for p in sel], [p["error_mm"] for p in sel], marker=marker, color=colour, s=40,
                   edgecolors=["black" if p["on_front"] else colour for p in sel], linewidths=1.5,
                   label="learned model" if kind == "learned" else "DFSPH setting", zorder=3)
        for k, p in enumerate(sel):  # staggered, so that points at the same place stay legible
            ax.annotate(p["label"], (p["time_ms"], p["error_mm"]), textcoords="offset points",
                        xytext=(4, 3 - 9 * (k % 3)), fontsize=7)
    on = [p for p in front if p["on_front"]]
    if on:
        ax.step([p["time_ms"] for p in on], [p["error_mm"] for p in on], where="post", color="black", lw=1,
                ls="--", label="Pareto front (black edge)", zorder=2)
    ax.set_xscale("log")
    ax.set_yscale("log")
    plain = matplotlib.ticker.FuncFormatter(lambda v, _: f"{v:g}")
    for axis in (ax.xaxis, ax.yaxis):
        axis.set_major_formatter(plain)
        axis.set_minor_formatter(plain)
    ax.set_xlabel("wall time per 50 Hz frame (ms)")
    ax.set_ylabel("mean particle distance to the reference run (mm)")
    ax.set_title(title, fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp)
    plt.close(fig)
    tmp.replace(path)
    return path
