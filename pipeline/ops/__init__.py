"""Continuous convolution and neighbour search (compiled kernels, PyTorch fallback, reference)."""
from pipeline.ops.cconv import ContinuousConv, cconv_apply, cconv_geometry, radius_search, restrict_to_radii, with_tap_order
from pipeline.ops.options import ConvOptions, Geometry, Neighbors, TapOrder

__all__ = ["ContinuousConv", "ConvOptions", "Geometry", "Neighbors", "TapOrder", "cconv_apply", "cconv_geometry",
           "radius_search", "restrict_to_radii", "with_tap_order"]
