"""lfcc::cpu_features (csrc/cpu_features.h): the CPU features the compiled kernels use, as Python sees them."""
import os
from pathlib import Path

import pytest
import torch
from conftest import under_scalar_kernels

from pipeline.ops import _ext

_ext.load()
NAMES = ("avx2_fma", "avx512f", "avx512bf16", "amx_bf16")
CPUINFO = Path("/proc/cpuinfo")


def features() -> list[str]:
    return list(torch.ops.lfcc.cpu_features())


def test_the_op_gives_known_names_in_order_and_the_wrapper_gives_the_same():
    names = features()
    assert names == [n for n in NAMES if n in names]
    assert _ext.cpu_features() == tuple(names)


@pytest.mark.skipif(not CPUINFO.exists(), reason="the CPU's flags as Linux lists them in /proc/cpuinfo")
def test_the_features_are_the_cpus_flags():
    flags = {word for line in CPUINFO.read_text().splitlines() if line.startswith("flags") for word in line.split()}
    has = {"avx2_fma": {"avx2", "fma"} <= flags, "avx512f": "avx512f" in flags,
           "avx512bf16": "avx512_bf16" in flags, "amx_bf16": "amx_bf16" in flags}
    scalar = os.environ.get("ATEN_CPU_CAPABILITY") == "default"
    assert features() == ([] if scalar else [n for n in NAMES if has[n]])


def test_aten_cpu_capability_default_turns_every_feature_off(tmp_path):
    assert under_scalar_kernels(__file__, "features", tmp_path / "features.pt") == []
