"""lfcc::cconv_tap_order: a geometry's entries sorted by tap once, shared by the applies on it."""
import dataclasses

import pytest
import torch

from pipeline.ops import ConvOptions, _ext, cconv_apply, cconv_geometry, radius_search, with_tap_order
from pipeline.ops.cconv import sorted_by_tap  # with_tap_order makes none where no kernel reads the order

_ext.load()
OPS = torch.ops.lfcc


def scene(n_out=101, interpolation="linear", seed=0, dtype=torch.float32):
    g = torch.Generator().manual_seed(seed)
    inp, out = torch.rand(300, 3, generator=g, dtype=dtype), torch.rand(n_out, 3, generator=g, dtype=dtype)
    out[:2] += 5.0  # rows without neighbours
    options = dataclasses.replace(ConvOptions(), interpolation=interpolation)
    return cconv_geometry(inp, out, 0.6, radius_search(inp, out, 0.3), options), g


@pytest.mark.parametrize("interpolation", ["linear", "nearest", "linear_border"])
def test_tap_order_is_each_rows_stable_sort_of_its_entries_by_tap(interpolation):
    geo, _ = scene(interpolation=interpolation)
    order = sorted_by_tap(geo).tap_order
    nb, C = geo.neighbors, geo.corner_index.shape[1]
    taps, neighbor_of_entry = 64, nb.index.repeat_interleave(C)
    for q in range(nb.row_splits.numel() - 1):
        e0, e1 = int(nb.row_splits[q]) * C, int(nb.row_splits[q + 1]) * C
        keys = geo.corner_index.reshape(-1)[e0:e1].long()
        perm = torch.sort(keys, stable=True).indices
        assert torch.equal(order.weight[e0:e1], geo.corner_weight.reshape(-1)[e0:e1][perm])
        assert torch.equal(order.neighbor[e0:e1].long(), neighbor_of_entry[e0:e1][perm])
        counts = torch.bincount(keys, minlength=taps)
        assert torch.equal(order.splits[q].long(), torch.cat([counts.new_zeros(1), counts.cumsum(0)]))


def outputs_and_grads(filters, feats, geo):
    W, f = filters.clone().requires_grad_(), feats.clone().requires_grad_()
    cw = geo.corner_weight.requires_grad_()  # in place: the tap order still serves it
    y = cconv_apply(W, f, geo)
    (y * torch.linspace(-1, 1, y.numel()).view_as(y)).sum().backward()
    grads = [y.detach(), W.grad, f.grad, cw.grad]
    cw.requires_grad_(False).grad = None
    return grads


@pytest.mark.parametrize("cin, cout, interpolation", [(64, 64, "linear"), (96, 32, "linear"),
                                                      (64, 32, "nearest"), (96, 32, "linear_border")])
@pytest.mark.parametrize("n_out", [7, 101])
def test_applies_on_a_shared_tap_order_keep_every_bit_of_the_per_call_sort(cin, cout, interpolation, n_out):
    geo, g = scene(n_out, interpolation)
    shared = sorted_by_tap(geo)
    filters, feats = torch.randn(4, 4, 4, cin, cout, generator=g) * 0.1, torch.randn(300, cin, generator=g)
    for a, b in zip(outputs_and_grads(filters, feats, shared), outputs_and_grads(filters, feats, geo)):
        assert torch.equal(a, b)
    with torch.no_grad():  # bf16 (fp32 where the CPU has no native bf16) takes the same rows
        assert torch.equal(cconv_apply(filters, feats, shared, precision="bf16"),
                           cconv_apply(filters, feats, geo, precision="bf16"))


def test_a_tap_order_serves_only_the_weights_it_was_made_from():
    geo, g = scene()
    shared = sorted_by_tap(geo)
    filters, feats = torch.randn(4, 4, 4, 64, 32, generator=g), torch.randn(300, 64, generator=g)
    other = shared._replace(corner_weight=shared.corner_weight * 2)
    assert torch.equal(cconv_apply(filters, feats, other), cconv_apply(filters, feats, geo._replace(
        corner_weight=other.corner_weight)))
    shared.corner_weight.mul_(3)  # changed in place after the sort: its copy in the order is stale
    assert not shared.tap_order.serves(shared.corner_weight)
    assert torch.equal(cconv_apply(filters, feats, shared), cconv_apply(filters, feats, geo))


def test_with_tap_order_sorts_only_where_a_kernel_reads_the_order(monkeypatch):
    geo, _ = scene()
    geo64, _ = scene(dtype=torch.float64)
    assert with_tap_order(geo64) is geo64
    assert (with_tap_order(geo).tap_order is not None) == ("avx2_fma" in _ext.cpu_features())
    monkeypatch.setattr(_ext, "cpu_features", lambda: ())  # as under ATEN_CPU_CAPABILITY=default
    assert with_tap_order(geo) is geo


def raw_args(geo, cin=64, cout=32):
    nb = geo.neighbors
    filters, feats = torch.randn(4, 4, 4, cin, cout), torch.randn(300, cin)
    return filters, feats, geo.corner_index, geo.corner_weight, nb.index, nb.row_splits


@pytest.mark.parametrize("change, message", [
    (lambda o: (o[0][:-1], o[1], o[2]), r"tap_splits must be int32 \[Nq, taps \+ 1\]"),
    (lambda o: (o[0], o[1][1:], o[2]), r"tap_weight must be float32 \[P \* C\]"),
    (lambda o: (o[0], o[1], o[2].long()), r"tap_neighbor must be int32 \[P \* C\]"),
    (lambda o: (o[0], None, o[2]), "come together"),
])
def test_a_tap_order_that_does_not_fit_the_geometry_is_rejected_clearly(change, message):
    geo, _ = scene()
    order = sorted_by_tap(geo).tap_order
    with pytest.raises(RuntimeError, match=message):
        OPS.cconv_apply(*raw_args(geo), False, *change((order.splits, order.weight, order.neighbor)))


def test_cconv_tap_order_rejects_what_it_cannot_sort():
    geo, _ = scene()
    nb = geo.neighbors
    with pytest.raises(RuntimeError, match=r"corner_index must lie in \[0, taps\) = \[0, 27\)"):
        OPS.cconv_tap_order(geo.corner_index, geo.corner_weight, nb.index, nb.row_splits, 27)
    with pytest.raises(RuntimeError, match="float32 corner weights"):
        OPS.cconv_tap_order(geo.corner_index, geo.corner_weight.double(), nb.index, nb.row_splits, 64)


def test_opcheck_passes_for_the_tap_order_and_an_apply_on_it():
    geo, _ = scene(n_out=9)
    nb = geo.neighbors
    torch.library.opcheck(OPS.cconv_tap_order.default, (geo.corner_index, geo.corner_weight, nb.index,
                                                         nb.row_splits, 64))
    order = sorted_by_tap(geo).tap_order
    filters, feats, *rest = raw_args(geo)
    torch.library.opcheck(OPS.cconv_apply.default, (filters.requires_grad_(), feats.requires_grad_(), *rest,
                                                    False, order.splits, order.weight, order.neighbor))


@pytest.mark.skipif("avx2_fma" not in _ext.cpu_features(), reason="the tap-ordered rows are AVX2 code")
def test_an_apply_given_a_tap_order_sums_its_entries():
    geo, _ = scene()
    order = sorted_by_tap(geo).tap_order
    args = raw_args(geo)
    assert OPS.cconv_apply(*args).abs().max() > 0
    # the order's weights, not the geometry's, are what the rows sum: zeroed, the output is zero
    assert torch.equal(OPS.cconv_apply(*args, False, order.splits, torch.zeros_like(order.weight), order.neighbor),
                       torch.zeros(geo.neighbors.row_splits.numel() - 1, 32))
