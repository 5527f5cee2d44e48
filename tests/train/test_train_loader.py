"""Training batches through the DataLoader: the same clips in the same order with any number of workers,
resumable at (epoch, taken), the time spent waiting for them counted."""
import math

import pytest
import torch

from pipeline.store.dataset import ClipDataset
from pipeline.train.batches import Batches


def dataset(store, **kw):
    return ClipDataset(store.path, "train", shuffle_buffer=4, seed=3, **kw)


def same(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(v, b[k]) if isinstance(v, torch.Tensor) else v == b[k]
                                        for k, v in a.items())


def test_an_epoch_takes_every_clip_once_in_a_new_order_and_rotation(tiny_data):
    _, store = tiny_data
    ds = dataset(store)
    first, second = ds.order(0), ds.order(1)
    assert sorted(i for i, _ in first) == sorted(i for i, _ in second) == list(range(len(ds)))
    assert first != second and first == dataset(store).order(0)  # from (seed, epoch) alone
    assert all(0 <= a < 2 * math.pi for _, a in first)
    assert all(a is None for _, a in dataset(store, rotate=False).order(0))


@pytest.mark.parametrize("workers", [0, 2])
def test_the_loader_yields_the_clips_loaded_directly_in_training_order(tiny_data, workers):
    """Batches of 5 over 18 clips: batches span epochs; each sample equals the one loaded in this process."""
    _, store = tiny_data
    ds = dataset(store)
    direct = [ds[key] for epoch in range(3) for key in ds.order(epoch)]
    with Batches(dataset(store), 5, num_workers=workers) as batches:
        loaded = []
        for k in range(9):
            loaded += batches.next()
            assert (batches.epoch, batches.taken) == divmod(5 * (k + 1), len(ds))
    assert [(s["scene_id"], s["frame"]) for s in loaded] == [(s["scene_id"], s["frame"]) for s in direct[:45]]
    assert all(same(a, b) for a, b in zip(loaded, direct))
    assert batches.wait_s > 0


def test_batches_resumed_at_their_position_go_on_as_if_never_stopped(tiny_data):
    _, store = tiny_data
    with Batches(dataset(store), 4, num_workers=2) as whole:
        through = [whole.next() for _ in range(8)]
    with Batches(dataset(store), 4) as first:
        for _ in range(5):
            first.next()
        epoch, taken = first.epoch, first.taken
    assert (epoch, taken) == (1, 2)
    with Batches(dataset(store), 4, epoch, taken, num_workers=2) as resumed:
        rest = [resumed.next() for _ in range(3)]
    assert all(same(a, b) for x, y in zip(through[5:], rest) for a, b in zip(x, y))
