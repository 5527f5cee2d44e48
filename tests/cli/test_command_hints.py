"""Every `lfcc ...` command that a message, a docstring or a help text names is one the CLI runs."""
import ast
import re
from pathlib import Path

import pipeline
from pipeline.cli import STAGES, SUBCOMMANDS

ROOT = Path(pipeline.__file__).parent
HINT = re.compile(r"`lfcc ([^`]*)`")


def named_commands() -> list[tuple[str, str]]:
    """(module, the words after `lfcc`) for each backquoted command in the package's string literals."""
    found = []
    for path in ROOT.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Constant) and isinstance(node.value, str):
                found += [(path.name, m) for m in HINT.findall(node.value)]
    return found


TOP_LEVEL_OPTIONS = ("--version", "--help", "-h")  # what pipeline.cli.main answers before any stage


def runs(words: str) -> bool:
    """Whether `lfcc <words>` names a stage (and, for a stage with subcommands, a real one or none), a
    placeholder for one (`lfcc <stage> ...`) or a top-level option."""
    first = words.split()[0] if words.split() else ""
    if first.startswith("<") or first in TOP_LEVEL_OPTIONS:
        return True
    args = [w for w in words.split() if "=" not in w and not w.startswith(("+", "<", "-", "."))]
    if not args or args[0] not in STAGES:
        return False
    subcommands = {sub for stage, sub in SUBCOMMANDS if stage == args[0]}
    return len(args) == 1 or args[1] in subcommands or not subcommands or "|" in args[1]


def test_every_named_command_is_one_the_cli_runs():
    named = named_commands()
    assert len(named) > 50  # the scan sees the package's hints
    assert [(module, words) for module, words in named if not runs(words)] == []


def test_a_command_the_cli_does_not_run_is_caught():
    assert not runs("data-export") and not runs("data exprt") and not runs("evaluate") and not runs("--versio")
    assert runs("data export dataset.export_walls=all") and runs("train model.particle_radius=0.02")
