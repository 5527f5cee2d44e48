"""Stages meet only through their artifacts and library modules (docs/architecture.md): no module
imports another package's stage entry module (a module with a top-level `run(cfg)`), except the
pipelines that run stages one after another."""
import ast
from pathlib import Path

import pipeline
from pipeline.cli import STAGES, SUBCOMMANDS

ROOT = Path(pipeline.__file__).parent
ORCHESTRATORS = {"pipeline.data", "pipeline.demo"}  # `lfcc data` and `lfcc demo` run stages in turn


def module_name(path: Path) -> str:
    parts = path.relative_to(ROOT.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {module_name(p): ast.parse(p.read_text()) for p in ROOT.rglob("*.py")}


def imported(tree) -> set[str]:
    """Every module an import statement names, at any depth (imports inside functions too)."""
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            names |= {node.module} | {f"{node.module}.{a.name}" for a in node.names}
    return names


def entry_modules() -> set[str]:
    return {name for name, tree in MODULES.items()
            if any(isinstance(n, ast.FunctionDef) and n.name == "run" for n in tree.body)}


def package(name: str) -> str:
    return ".".join(name.split(".")[:2])


def test_every_command_runs_an_entry_module():
    targets = {s.target.split(":")[0] for s in [*STAGES.values(), *SUBCOMMANDS.values()] if s.target}
    assert targets <= entry_modules()
    assert {"pipeline.train.stage", "pipeline.evaluate.stage", "pipeline.groundtruth.stage"} <= entry_modules()


def test_no_stage_imports_another_stage_entry_module():
    entries = entry_modules()
    crossing = sorted((name, other) for name, tree in MODULES.items() for other in imported(tree)
                      if other in entries and package(other) != package(name))
    assert [c for c in crossing if c[0] not in ORCHESTRATORS] == []
    assert ("pipeline.data", "pipeline.groundtruth.stage") in crossing  # the check sees the imports it allows


# The layers, bottom up (docs/architecture.md): a module imports only from its own package or from a lower
# layer, at module level or inside a function alike. Stage packages on one layer do not import each other.
LAYERS = [
    {"ops"},
    {"paths", "errors", "tables", "dotted", "allocator", "locks", "versions", "timing"},
    {"config", "tracking"},
    {"scenes"},
    {"groundtruth"},
    {"store"},
    {"model", "metrics"},
    {"train", "evaluate", "rollout"},
    {"report", "estimate", "bench"},
    {"data", "demo", "cli"},
]
LAYER = {name: level for level, names in enumerate(LAYERS) for name in names}
SIBLINGS_APART = {7, 8}  # the stage layers: stages meet through artifacts, not each other's code


def part(name: str) -> str | None:
    """The top-level part of the package a module belongs to: `model` for pipeline.model.loss."""
    parts = name.split(".")
    return parts[1] if len(parts) > 1 and parts[0] == "pipeline" else None


def internal_imports(tree) -> set[str]:
    return {n for n in imported(tree) if n.startswith("pipeline.")}


def wrong_way(modules: dict) -> list[tuple[str, str]]:
    found = []
    for name, tree in modules.items():
        for other in internal_imports(tree):
            a, b = part(name), part(other)
            if a == b or a is None or b is None:
                continue
            if LAYER[b] > LAYER[a] or (LAYER[b] == LAYER[a] and LAYER[a] in SIBLINGS_APART):
                found.append((name, other))
    return sorted(found)


def module_imports(tree, modules: dict) -> set[str]:
    """The modules an import loads: `from pkg import sub` loads pkg.sub (pkg is already loading), not pkg."""
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            subs = {f"{node.module}.{a.name}" for a in node.names} & set(modules)
            names |= subs if len(subs) == len(node.names) else {node.module} | subs
    return names & set(modules)


def circles(modules: dict) -> list[list[str]]:
    """Strongly connected groups of more than one module in the import graph (Tarjan)."""
    graph = {name: module_imports(tree, modules) - {name} for name, tree in modules.items()}
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while True:
                w = stack.pop()
                on.discard(w)
                group.append(w)
                if w == v:
                    break
            if len(group) > 1:
                out.append(sorted(group))

    for v in graph:
        if v not in index:
            visit(v)
    return out


def test_every_part_of_the_package_has_a_layer():
    assert {part(name) for name in MODULES} - {None} <= set(LAYER)


def test_no_import_runs_up_a_layer_or_across_stages():
    assert wrong_way(MODULES) == []


def test_the_import_graph_has_no_circle():
    assert circles(MODULES) == []


def test_the_layer_checks_catch_what_they_forbid():
    upward = dict(MODULES)
    upward["pipeline.config.extra"] = ast.parse("def f():\n    from pipeline.scenes import shapes\n")
    assert wrong_way(upward) == [("pipeline.config.extra", "pipeline.scenes"),
                                 ("pipeline.config.extra", "pipeline.scenes.shapes")]
    across = dict(MODULES)
    across["pipeline.train.extra"] = ast.parse("from pipeline.evaluate import protocol\n")
    assert ("pipeline.train.extra", "pipeline.evaluate") in wrong_way(across)
    loop = {"pipeline.a.x": ast.parse("import pipeline.a.y\n"), "pipeline.a.y": ast.parse("import pipeline.a.x\n")}
    assert circles(loop) == [["pipeline.a.x", "pipeline.a.y"]]
