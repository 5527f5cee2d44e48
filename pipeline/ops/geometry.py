"""The named results the convolution's implementations share: neighbour lists and per-pair taps."""
from __future__ import annotations

from typing import NamedTuple

import torch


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
