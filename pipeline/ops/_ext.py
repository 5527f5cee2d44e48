"""Loads the compiled ops (`pipeline._C`) once; a missing build names its fix."""
from __future__ import annotations

import functools
import importlib


class ExtensionMissingError(RuntimeError):
    pass


@functools.cache
def load() -> None:
    """Import `pipeline._C`, which registers torch.ops.lfcc.*; raise a clear error if it is not built."""
    try:
        importlib.import_module("pipeline._C")
    except ImportError as err:
        raise ExtensionMissingError(
            "the compiled lfcc ops (pipeline._C) are not built or do not match this torch: "
            "run `make setup` (it runs `pip install -e . --no-build-isolation`). "
            f"Import error: {err}"
        ) from err
    from pipeline.ops import registration  # noqa: F401  (autograd + fake kernels)


def build_info() -> str:
    load()
    import torch

    return torch.ops.lfcc.build_info()


@functools.cache
def cpu_features() -> tuple[str, ...]:
    """The CPU features the compiled kernels use here (lfcc::cpu_features, csrc/cpu_features.h): some of
    "avx2_fma", "avx512f", "avx512bf16", "amx_bf16"; none under ATEN_CPU_CAPABILITY=default (scalar kernels)."""
    load()
    import torch

    return tuple(torch.ops.lfcc.cpu_features())
