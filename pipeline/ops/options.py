"""Options of the continuous convolution: what a config may name, importable without torch."""
from __future__ import annotations

from dataclasses import dataclass

INTERPOLATIONS = ("linear", "linear_border", "nearest")
MAPPINGS = ("ball_to_cube_volume_preserving", "ball_to_cube_radial", "identity")
WINDOWS = ("poly6", "none")


class Bf16BackwardError(RuntimeError):
    """A gradient asked of a bf16 (inference-only) apply."""


@dataclass(frozen=True)
class ConvOptions:
    """How relative positions become filter taps (Open3D ContinuousConv semantics).

    kernel_size is (kz, ky, kx), the filter layout [kz, ky, kx, Cin, Cout].
    """

    kernel_size: tuple[int, int, int] = (4, 4, 4)
    interpolation: str = "linear"
    mapping: str = "ball_to_cube_volume_preserving"
    align_corners: bool = True
    window: str = "poly6"
    normalize: bool = False

    def __post_init__(self) -> None:
        ks = tuple(int(k) for k in self.kernel_size)
        if len(ks) != 3 or min(ks) < 1:
            raise ValueError(f"kernel_size={list(self.kernel_size)} must be three ints >= 1 (kz, ky, kx)")
        object.__setattr__(self, "kernel_size", ks)
        for name, allowed in (("interpolation", INTERPOLATIONS), ("mapping", MAPPINGS), ("window", WINDOWS)):
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name}={getattr(self, name)!r} is not allowed; choose one of: {', '.join(allowed)}")


def check_antisymmetric(options: ConvOptions) -> None:
    """Whether the antisymmetric convolution's pairs cancel under these options (csrc/cconv/cconv.h); a
    ValueError naming the option that breaks it. Every mapping is odd and both grids are symmetric, so what
    is left are nearest taps (rounding half away from zero sends -d to the mirrored tap except at ties) and
    normalisation (each row's own 1/psi scales pair (i, j) and pair (j, i) differently)."""
    if options.interpolation == "nearest":
        raise ValueError("interpolation='nearest' is not supported by the antisymmetric convolution (its ties do "
                         "not round to the mirrored tap); use linear or linear_border")
    if options.normalize:
        raise ValueError("normalize=True is not supported by the antisymmetric convolution (each query's own "
                         "normaliser breaks the cancellation of its pairs)")
