"""Continuous convolution and neighbour search (compiled kernels, PyTorch fallback, reference).

Names load on first use (PEP 562), so `pipeline.ops.options` (what a config may name) imports without torch.
"""
import importlib

_HOME = {"ContinuousConv": "cconv", "cconv_apply": "cconv", "cconv_apply_antisymmetric": "cconv",
         "cconv_geometry": "cconv", "radius_search": "cconv",
         "restrict_to_radii": "cconv", "with_tap_order": "cconv", "ConvOptions": "options", "Geometry": "geometry",
         "Neighbors": "geometry", "TapOrder": "geometry"}

__all__ = sorted(_HOME)


def __getattr__(name: str):
    if name not in _HOME:
        raise AttributeError(f"module 'pipeline.ops' has no attribute {name!r}")
    return getattr(importlib.import_module(f"pipeline.ops.{_HOME[name]}"), name)
