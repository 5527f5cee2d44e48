"""`lfcc <stage> [hydra overrides]`: dispatch to one Hydra app per stage; no stage logic here."""
from __future__ import annotations

import importlib
import os
import sys
import traceback
from dataclasses import dataclass
from typing import NoReturn

EXIT_CONFIG = 2
EXIT_INTERNAL = 70  # EX_SOFTWARE: a bug in lfcc, not a user's mistake


@dataclass(frozen=True)
class Stage:
    config: str  # primary config in conf/
    target: str  # "module:function" taking the composed DictConfig
    help: str


STAGES: dict[str, Stage] = {
    "data": Stage("data", "pipeline.data:run", "stages 1-3 as one tracked pipeline: scenes -> ground truth -> "
                  "zarr store (`lfcc data verify|export|import`: check a store, HDF5 interchange)"),
    "scenes": Stage("data", "pipeline.scenes.stage:run", "stage 1: sample scene specs (JSON) over the 10 containers"),
    "groundtruth": Stage("data", "pipeline.groundtruth.stage:run",
                         "stage 2: DFSPH ground truth through SPlisHSPlasH, one process per scene"),
    "shard": Stage("data", "pipeline.store.stage:run", "stage 3: write finished scenes into the versioned zarr store"),
    "train": Stage("train", "pipeline.train.stage:run", "stage 4: train the network (or an ablation / baseline) on the store"),
    "eval": Stage("eval", "pipeline.evaluate.stage:run", "stage 5: Table 1/2 metrics, rollouts and timing for a trained model"),
    "report": Stage("report", "pipeline.report.stage:run",
                    "Table 1/2 (Markdown, LaTeX) from the evaluated runs; +sweep=accuracy_cost: error vs time per frame"),
    "rollout": Stage("rollout", "pipeline.rollout.stage:run",
                     "the learned simulator on a scene (emitters, npz/PLY/VTK exports, render); "
                     "+suite=stability: the hard cases, learned and DFSPH"),
    "estimate": Stage("estimate", "pipeline.estimate.stage:run",
                      "viscosity of observed scenes by backpropagation through a trained model (Table 3)"),
    "bench": Stage("bench", "pipeline.bench.stage:run", "side-by-side timings (bench.target=ops|groundtruth|train)"),
    "demo": Stage("demo", "pipeline.demo:run",
                  "the whole pipeline on the small demo preset (what `make demo` runs)"),
}
SUBCOMMANDS = {
    ("data", "verify"): Stage("data", "pipeline.store.stage:verify", "check a store"),
    ("data", "export"): Stage("data", "pipeline.store.stage:export", "store -> LagrangeBench-style HDF5"),
    ("data", "import"): Stage("data", "pipeline.store.stage:import_", "LagrangeBench-style HDF5 -> store"),
}


def _usage() -> str:
    width = max(map(len, STAGES))
    lines = ["usage: lfcc <stage> [hydra overrides]   (lfcc <stage> --help, lfcc <stage> --cfg job)",
             "       lfcc --version", "", "stages:"]
    lines += [f"  {name:<{width}}  {s.help}" for name, s in STAGES.items()]
    lines += ["", "Examples: make data | lfcc train +experiment=ablation_no_window | lfcc eval",
              "Multirun: lfcc data -m dataset.seed=0,1 hydra/launcher=joblib (or submitit_slurm on a cluster)"]
    return "\n".join(lines)


def _print_versions() -> None:
    from pipeline.versions import versions

    for k, v in versions().items():
        print(f"{k}: {v}")


HYDRA_VALUE_FLAGS = {"-c", "--cfg", "-p", "--package", "-cp", "--config-path", "-cn", "--config-name", "-cd",
                     "--config-dir", "--experimental-rerun"}
INFO_CHOICES = {"all", "config", "defaults", "defaults-tree", "plugins", "searchpath"}


def _split_hydra_args(args: list[str]) -> tuple[list[str], list[str]]:
    """(Hydra's flags with their values, the overrides): Hydra wants the overrides in one run."""
    flags, overrides, k = [], [], 0
    while k < len(args):
        a = args[k]
        if a.startswith("-"):
            flags.append(a)
            takes_value = a in HYDRA_VALUE_FLAGS or (a == "--info" and k + 1 < len(args)
                                                      and args[k + 1] in INFO_CHOICES)
            if takes_value and k + 1 < len(args):
                flags.append(args[k + 1])
                k += 1
        else:
            overrides.append(a)
        k += 1
    return flags, overrides


def _hydra_flags(args: list[str]) -> bool:
    """Whether Hydra itself handles these args (help, config printing, multirun) before any work."""
    return any(a.startswith("-") for a in args)


def _precheck(name: str, stage: Stage, overrides: list[str]):
    """The composed, validated config, before any work; exit 2 naming the key if it is wrong."""
    from hydra import compose, initialize_config_dir
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    from pipeline import config
    from pipeline.paths import CONF_DIR

    plain = [o for o in overrides if not o.lstrip("+~").startswith("hydra")]
    try:
        with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3", job_name=name):
            cfg = compose(config_name=stage.config, overrides=plain)
        config.validate(cfg)
    except (AssertionError, AttributeError):  # OmegaConf, setting a key under a null node
        off = sorted({o.split("=")[0].split(".")[2] for o in plain if o.startswith("scene.effects.")
                      and o.count(".") > 2})
        hint = (f"scene.effects.{off[0]} is off (null): turn it on first with +effects={off[0]}" if off
                else "a key under a null (absent) config node cannot be set: give the whole node")
        print(f"lfcc {name}: config error: {hint} (overrides: {' '.join(plain)})", file=sys.stderr)
        raise SystemExit(EXIT_CONFIG) from None
    except (HydraException, OmegaConfBaseException, config.ConfigError, ValueError) as err:
        msg = str(err).strip()
        cause = err.__cause__
        while cause is not None:  # Hydra wraps the OmegaConf error that names the key and type
            msg += f"\n  {str(cause).strip()}"
            cause = cause.__cause__
        print(f"lfcc {name}: config error: {msg}\n(see `lfcc {name} --cfg job` for the composed config, "
              f"`lfcc {name} --help` for the groups)", file=sys.stderr)
        raise SystemExit(EXIT_CONFIG) from None
    return cfg


def _check_root(name: str, cfg) -> None:
    """Make the output root before Hydra makes its run folder in it: one clear line if it cannot be."""
    from pipeline.errors import LfccError
    from pipeline.paths import ensure_root

    try:
        ensure_root(cfg.paths.root)
    except LfccError as err:
        print(f"lfcc {name}: {err}", file=sys.stderr)
        raise SystemExit(err.exit_code) from None


def _run_task(name: str, stage: Stage, cfg):
    """The stage on a validated config; a user's error becomes one line and its exit code."""
    from pipeline import config
    from pipeline.allocator import keep_freed_memory
    from pipeline.errors import LfccError

    try:
        config.validate(cfg)
    except (config.ConfigError, ValueError) as err:
        print(f"lfcc {name}: config error: {err}", file=sys.stderr)
        raise SystemExit(EXIT_CONFIG) from None
    module, func = stage.target.split(":")
    keep_freed_memory()
    try:
        return getattr(importlib.import_module(module), func)(cfg)
    except LfccError as err:
        if os.environ.get("LFCC_DEBUG"):
            traceback.print_exc()
        print(f"lfcc {name}: {err}", file=sys.stderr)
        raise SystemExit(err.exit_code) from None
    except KeyboardInterrupt:
        print(f"lfcc {name}: interrupted; finished work is kept, rerun the same command to resume", file=sys.stderr)
        raise SystemExit(130) from None
    except Exception as err:  # noqa: BLE001 (a full disk, or a bug: say which in one line)
        _exit_on_unexpected(name, err, cfg.paths.root)


def _exit_on_unexpected(name: str, err: Exception, root) -> NoReturn:
    """An error no lfcc code raised for the user: a full disk is still the user's to fix (exit 1, the path and
    the free space); anything else is a bug (exit 70)."""
    from pipeline.errors import DiskFull

    if os.environ.get("LFCC_DEBUG"):
        traceback.print_exception(err)
    full = DiskFull.behind(err, root)
    if full is not None:
        print(f"lfcc {name}: {full}", file=sys.stderr)
        raise SystemExit(full.exit_code) from None
    print(f"lfcc {name}: internal error {type(err).__name__}: {err}\n(rerun with LFCC_DEBUG=1 for the "
          f"traceback, and please report it)", file=sys.stderr)
    raise SystemExit(EXIT_INTERNAL) from None


def _run_hydra(name: str, stage: Stage, args: list[str]) -> None:
    import hydra

    from pipeline import config
    from pipeline.paths import CONF_DIR

    config.register()
    checked = None if _hydra_flags(args) else _precheck(name, stage, args)
    if checked is not None:
        _check_root(name, checked)

    @hydra.main(config_path=str(CONF_DIR), config_name=stage.config, version_base="1.3")
    def app(cfg):
        return _run_task(name, stage, cfg)

    flags, overrides = _split_hydra_args(args)
    sys.argv = [f"lfcc-{name}", *flags, *overrides, f"hydra.job.name={name}"]
    if checked is None:  # --help, --cfg, -m ...: Hydra reports its own errors
        app()
        return
    saved = os.environ.get("HYDRA_FULL_ERROR")
    os.environ["HYDRA_FULL_ERROR"] = "1"  # Hydra's own errors (making its run folder) raised to us, not printed
    try:
        app()
    except Exception as err:  # noqa: BLE001 (the stage's own are handled in _run_task)
        _exit_on_unexpected(name, err, checked.paths.root)
    finally:
        if saved is None:
            del os.environ["HYDRA_FULL_ERROR"]
        else:
            os.environ["HYDRA_FULL_ERROR"] = saved


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(_usage())
        return 0 if argv else EXIT_CONFIG
    if argv[0] == "--version":
        _print_versions()
        return 0
    name, args = argv[0], argv[1:]
    stage = STAGES.get(name)
    if stage is None:
        print(f"lfcc: unknown stage {name!r}.\n\n{_usage()}", file=sys.stderr)
        return EXIT_CONFIG
    if args and (name, args[0]) in SUBCOMMANDS:
        stage = SUBCOMMANDS[(name, args[0])]
        name, args = f"{name} {args[0]}", args[1:]
    _run_hydra(name.replace(" ", "-"), stage, args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
