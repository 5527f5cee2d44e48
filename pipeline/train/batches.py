"""Training batches through a torch DataLoader, resumable at (epoch, samples taken in it).

The main process names every batch (EpochBatches: the dataset's order, epoch after epoch, a
batch may span two); train.num_workers worker processes only load them, so any number of
workers gives the same clips in the same order, and a resumed run goes on where the
checkpoint left off. The time spent waiting for batches is counted (data_wait_fraction).
"""
from __future__ import annotations

import time
from collections.abc import Iterator

import torch

from pipeline.store.dataset import ClipDataset, Key

PREFETCH_BATCHES = 2  # batches each worker loads ahead (torch's default, named)


def to_device(s: dict, device, non_blocking: bool = False) -> dict:
    return {k: v.to(device, non_blocking=non_blocking) if isinstance(v, torch.Tensor) else v for k, v in s.items()}


class EpochBatches(torch.utils.data.Sampler):
    """Endless batches of keys from (epoch, taken) on: one iterator spans every epoch, so workers start
    once per run."""

    def __init__(self, dataset: ClipDataset, batch_size: int, epoch: int = 0, taken: int = 0):
        self.dataset, self.batch_size, self.epoch, self.taken = dataset, batch_size, epoch, taken

    def __iter__(self) -> Iterator[list[Key]]:
        epoch, taken, batch = self.epoch, self.taken, []
        while True:
            for key in self.dataset.order(epoch)[taken:]:
                batch.append(key)
                if len(batch) == self.batch_size:
                    yield batch
                    batch = []
            epoch, taken = epoch + 1, 0


class Batches:
    """Endless batches of samples on `device`; .epoch and .taken are where the next batch starts (what a
    checkpoint records: the loader's prefetching runs ahead of it), .wait_s the seconds spent in next()."""

    def __init__(self, dataset: ClipDataset, batch_size: int, epoch: int = 0, taken: int = 0,
                 num_workers: int = 0, device: torch.device = torch.device("cpu")):
        self.size, self.batch_size, self.epoch, self.taken = len(dataset), batch_size, epoch, taken
        self.device, self.wait_s = device, 0.0
        pinned = device.type == "cuda"
        loader = torch.utils.data.DataLoader(
            dataset, batch_sampler=EpochBatches(dataset, batch_size, epoch, taken), num_workers=num_workers,
            collate_fn=list, pin_memory=pinned, prefetch_factor=PREFETCH_BATCHES if num_workers else None,
            # its own generator: creating the iterator draws a seed, which must not move torch's global RNG
            # (a checkpoint records that, and a resumed run would draw again)
            generator=torch.Generator())
        self._non_blocking = pinned
        self._it = iter(loader)

    def next(self) -> list[dict]:
        t0 = time.perf_counter()
        batch = [to_device(s, self.device, self._non_blocking) for s in next(self._it)]
        self.wait_s += time.perf_counter() - t0
        more, self.taken = divmod(self.taken + self.batch_size, self.size)
        self.epoch += more
        return batch

    def __enter__(self) -> "Batches":
        return self

    def __exit__(self, *exc) -> None:  # stops the workers: the iterator shuts them down when it goes
        self._it = None
