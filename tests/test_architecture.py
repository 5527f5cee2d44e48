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
