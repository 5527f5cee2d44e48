"""Stability suites of several models side by side: which cases each passes and, where it fails, the figure
that failed it (from each suite's stability.json, `lfcc rollout +suite=...`). Only suites run alike (the same
suite, frame cap and guards) are put beside each other."""
from __future__ import annotations

import statistics
from collections import defaultdict
from pathlib import Path

from pipeline import tables
from pipeline.paths import read_json


def _failed_figure(check: str, c: dict) -> str:
    """A failed check as its worst figure: '83.2 % left', 'energy +24 % (f50)', ..."""
    def at(key):
        return f" (f{c[key]['frame']})"

    if check == "left_total":
        return f"{100 * c['left_total']:.1f} % left"
    if check == "leaving_frame":
        return f"{100 * c['leaving_frame']['value']:.1f} % out{at('leaving_frame')}"
    if check == "energy_growth":
        return f"energy +{100 * c['energy_growth']['value']:.0f} %{at('energy_growth')}"
    if check == "compression_mean":
        return f"compression {100 * c['compression_mean']['value']:.0f} %{at('compression_mean')}"
    if check == "rest_drift_mm":
        return f"drift {c['drift_mm']['value']:.0f} mm"
    if check in ("speed_factor", "rest_speed"):
        return f"{c['max_speed']['value']:.1f} m/s{at('max_speed')}"
    return f"non-finite at f{c['first_nonfinite']['frame']}" if check == "nonfinite" else check


def verdict(c: dict) -> str:
    """One case's cell: 'pass', 'n/a' or '**fail**: <each failed check's figure>'."""
    if c["status"] != "fail":
        return c["status"]
    figures = dict.fromkeys(_failed_figure(f["check"], c) for f in c["failures"])  # speed checks can repeat
    return "**fail**: " + "; ".join(figures)


def _learned(suite: dict) -> list[dict]:
    return [c for c in suite["cases"] if c["simulator"] == "learned"]


def side_by_side(suites: list[dict]) -> str:
    """Markdown: one row per scene, one column per model's suite (their learned side), then each model's pass
    count and median learned time per frame."""
    scenes = list(dict.fromkeys(c["scene"] for s in suites for c in _learned(s)))
    cells = [{c["scene"]: c for c in _learned(s)} for s in suites]
    rows = [[scene, *(verdict(by[scene]) if scene in by else "–" for by in cells)] for scene in scenes]
    passed = [sum(c["status"] == "pass" for c in by.values()) for by in cells]
    rows.append(["**passed**", *(f"**{p} of {len(by)}**" for p, by in zip(passed, cells))])
    rows.append(["learned ms/frame (median over cases)", *(_median_ms(by.values()) for by in cells)])
    return tables.markdown(["scene", *(column_title(s) for s in suites)], rows)


def column_title(suite: dict) -> str:
    """The model's title, and its sub-stepping where the suite ran with it."""
    split = suite.get("substeps")
    name = suite["title"] or suite["model"]
    return name if not split else f"{name}, sub-steps (at most {split['most']}, {split['fraction']:g} of the radius)"


def _median_ms(cases) -> str:
    times = [c["ms_per_frame"] for c in cases if "ms_per_frame" in c]  # cases that ran (not n/a)
    return tables.fmt(statistics.median(times) if times else None, 1)


def _alike(suite: dict) -> tuple:
    return suite["suite"], suite.get("max_frames"), tuple(sorted((suite.get("guards") or {}).items()))


def comparisons(suite_files: list[Path]) -> list[tuple[str, str]]:
    """(heading, table) for each group of two or more models whose suites ran alike."""
    groups = defaultdict(list)
    for f in suite_files:
        suite = read_json(f, "rerun `lfcc rollout +suite=...` for this model")
        groups[_alike(suite)].append(suite)
    out = []
    for (name, max_frames, guards), suites in groups.items():
        if len(suites) < 2:
            continue
        on = [k for k, v in guards if v not in (None, False)]
        length = "every scene its full length" if max_frames is None else f"at most {max_frames} frames a scene"
        heading = f"Stability suite {name} side by side ({length}; {'guards: ' + ', '.join(on) if on else 'no guards'})"
        out.append((heading, side_by_side(sorted(suites, key=lambda s: s["model"]))))
    return out
