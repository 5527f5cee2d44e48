"""Options of the continuous convolution and the named results shared by its implementations."""
from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import torch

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
            raise ValueError(f"kernel_size must be three positive ints (kz, ky, kx), got {self.kernel_size!r}")
        object.__setattr__(self, "kernel_size", ks)
        for name, allowed in (("interpolation", INTERPOLATIONS), ("mapping", MAPPINGS), ("window", WINDOWS)):
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name} must be one of {', '.join(allowed)}; got {getattr(self, name)!r}")


def csr_rows(counts: torch.Tensor) -> torch.Tensor:
    """[sum(counts)] int64: the row of every entry of CSR lists whose rows hold counts[q] entries each."""
    return torch.repeat_interleave(torch.arange(counts.numel(), device=counts.device), counts)


class Neighbors(NamedTuple):
    """CSR neighbour lists: row q holds index[row_splits[q]:row_splits[q+1]]."""

    row_splits: torch.Tensor  # [M + 1] int64
    index: torch.Tensor  # [P] int64
    sqdist: torch.Tensor  # [P]

    @property
    def counts(self) -> torch.Tensor:
        """[M] int64: the neighbours of each query."""
        return self.row_splits[1:] - self.row_splits[:-1]

    @property
    def rows(self) -> torch.Tensor:
        """[P] int64: the query of each pair."""
        return csr_rows(self.counts)


class TapOrder(NamedTuple):
    """A geometry's (pair, corner) entries in tap order within each row (lfcc::cconv_tap_order), which the
    compiled float32 applies of 64 and 96 channels would otherwise sort per call. It serves only the
    corner_weight tensor it was made from, at the version it had then (`made_from`, `version`)."""

    splits: torch.Tensor  # [M, taps + 1] int32: row q's tap t entries are [splits[q, t], splits[q, t + 1])
    weight: torch.Tensor  # [P * C] float32, offset by row q's first entry (row_splits[q] * C)
    neighbor: torch.Tensor  # [P * C] int32
    made_from: torch.Tensor
    version: int

    def serves(self, corner_weight: torch.Tensor) -> bool:
        return corner_weight is self.made_from and corner_weight._version == self.version


class Geometry(NamedTuple):
    """Per-pair filter taps and weights (window, interpolation, normalisation folded in)."""

    neighbors: Neighbors
    corner_index: torch.Tensor  # [P, C] int32
    corner_weight: torch.Tensor  # [P, C]
    tap_order: TapOrder | None = None  # with_tap_order's, shared by the layers on this geometry
