"""Builds the compiled ops `pipeline._C` from csrc/ (metadata lives in pyproject.toml)."""
import glob
import os

import torch
from setuptools import setup
from torch.utils.cpp_extension import BuildExtension, CppExtension

# LFCC_PORTABLE=1 builds without -march=native (for wheels shared between machines).
# -ffp-contract=off: no fused multiply-adds, so distances and windows round as in the
# PyTorch path (csrc/radius_search/radius_search.h, "Rounding").
flags = ["-O3", "-fopenmp", "-std=c++17", "-ffp-contract=off"]
if os.environ.get("LFCC_PORTABLE") != "1":
    flags.append("-march=native")
info = f"torch {torch.__version__}, flags {' '.join(flags)}"

setup(
    ext_modules=[
        CppExtension(
            "pipeline._C",
            sorted(glob.glob("csrc/*.cpp") + glob.glob("csrc/*/*.cpp")),
            extra_compile_args=flags + [f'-DLFCC_BUILD_INFO="{info}"'],
            extra_link_args=["-fopenmp"],
        )
    ],
    cmdclass={"build_ext": BuildExtension},
)
