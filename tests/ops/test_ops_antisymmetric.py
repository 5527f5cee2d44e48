"""The momentum-conserving (antisymmetric) convolution: values against the slow reference, which evaluates
W at -d itself, gradients by gradcheck, opcheck, and the property it exists for: over an isolated system
the outputs sum to zero."""
import dataclasses
import itertools

import pytest
import torch

from pipeline.ops import (ContinuousConv, ConvOptions, _ext, cconv_apply, cconv_apply_antisymmetric,
                          cconv_geometry, radius_search)
import reference
from pipeline.ops.options import MAPPINGS

_ext.load()
F64 = torch.float64
OPTIONS = [ConvOptions((3, 4, 5), i, m, a, w) for i, m, a, w in
           itertools.product(("linear", "linear_border"), MAPPINGS, (True, False), ("poly6", "none"))]


def randn(*shape, seed, dtype=F64):
    return torch.randn(*shape, generator=torch.Generator().manual_seed(seed), dtype=dtype)


@pytest.mark.parametrize("options", OPTIONS, ids=str)
def test_values_match_reference_evaluated_at_minus_d(options):
    inp, out = reference.ragged_scene(n_inp=30, n_out=20)
    nb = radius_search(inp, out, 0.3)
    W, f, h = randn(*options.kernel_size, 2, 3, seed=1), randn(len(inp), 2, seed=2), randn(len(out), 2, seed=3)
    ref = reference.antisymmetric_conv(W, f, h, inp, out, 0.6, reference.neighbour_lists(nb), options)
    for backend in ("compiled", "torch"):
        geo = cconv_geometry(inp, out, 0.6, nb, options, backend=backend)
        ours = cconv_apply_antisymmetric(W, f, h, geo, options, backend=backend)
        torch.testing.assert_close(ours, ref, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("cin, cout", [(64, 3), (8, 16), (96, 64)], ids=["features_first", "panels", "patches_96"])
def test_float32_paths_match_reference(cin, cout):
    options = ConvOptions()
    inp, out = reference.ragged_scene(seed=4, n_inp=40, n_out=25)
    nb = radius_search(inp, out, 0.3)
    W, f, h = randn(4, 4, 4, cin, cout, seed=5), randn(len(inp), cin, seed=6), randn(len(out), cin, seed=7)
    ref = reference.antisymmetric_conv(W, f, h, inp, out, 0.6, reference.neighbour_lists(nb), options)
    geo = cconv_geometry(inp.float(), out.float(), 0.6, nb, options)
    ours = cconv_apply_antisymmetric(W.float(), f.float(), h.float(), geo, options)
    torch.testing.assert_close(ours.double(), ref, rtol=1e-4, atol=1e-4 * float(ref.abs().max()))


@pytest.mark.parametrize("options", [ConvOptions(), ConvOptions((3, 2, 4), "linear_border", "ball_to_cube_radial",
                                                                False, "none")], ids=str)
@pytest.mark.parametrize("cin, cout", [(2, 2), (8, 2)], ids=["patches", "features_first"])
def test_gradcheck_filters_features_query_features_positions(options, cin, cout):
    inp0, out0 = reference.ragged_scene(seed=8, n_inp=12, n_out=8)
    nb = radius_search(inp0, out0, 0.35)
    W = randn(*options.kernel_size, cin, cout, seed=9).requires_grad_()
    f, h = randn(len(inp0), cin, seed=10).requires_grad_(), randn(len(out0), cin, seed=11).requires_grad_()
    inp, out = inp0.clone().requires_grad_(), out0.clone().requires_grad_()

    def fn(W, f, h, inp, out):
        return cconv_apply_antisymmetric(W, f, h, cconv_geometry(inp, out, 0.7, nb, options), options)

    assert torch.autograd.gradcheck(fn, (W, f, h, inp, out), eps=1e-6, atol=1e-6, rtol=1e-5)


def test_gradients_match_autograd_through_reference():
    options = ConvOptions()
    inp0, out0 = reference.ragged_scene(seed=12, n_inp=16, n_out=10)
    nb = radius_search(inp0, out0, 0.3)
    W0, f0, h0 = randn(4, 4, 4, 2, 3, seed=13), randn(16, 2, seed=14), randn(10, 2, seed=15)
    grads = []
    for impl in ("ours", "reference"):
        W, f, h, inp, out = (t.clone().requires_grad_() for t in (W0, f0, h0, inp0, out0))
        if impl == "ours":
            y = cconv_apply_antisymmetric(W, f, h, cconv_geometry(inp, out, 0.6, nb, options), options)
        else:
            y = reference.antisymmetric_conv(W, f, h, inp, out, 0.6, reference.neighbour_lists(nb), options)
        (y * torch.linspace(-1, 1, y.numel(), dtype=F64).view_as(y)).sum().backward()
        grads.append([W.grad, f.grad, h.grad, inp.grad, out.grad])
    for a, b in zip(*grads):
        torch.testing.assert_close(a, b, rtol=1e-9, atol=1e-11)


def isolated_system(n, dtype, seed=16):
    """A blob of n points, each its own system's query, its neighbours within 0.1 (itself left out)."""
    pos = randn(n, 3, seed=seed, dtype=dtype) * 0.1
    return pos, radius_search(pos, pos, 0.1, ignore_query_point=True)


@pytest.mark.parametrize("dtype, cin, cout", [(F64, 4, 3), (torch.float32, 64, 3), (torch.float32, 16, 16)],
                         ids=["f64", "f32_features_first", "f32_panels"])
def test_outputs_of_an_isolated_system_sum_to_zero(dtype, cin, cout):
    options = ConvOptions()
    pos, nb = isolated_system(300, dtype)
    assert nb.counts.float().mean() > 20
    W, f = randn(4, 4, 4, cin, cout, seed=17, dtype=dtype), randn(len(pos), cin, seed=18, dtype=dtype)
    geo = cconv_geometry(pos, pos, 0.2, nb, options)
    out = cconv_apply_antisymmetric(W, f, f, geo, options)
    scale = float(out.abs().sum(0).max())
    eps = torch.finfo(dtype).eps
    assert float(out.sum(0).abs().max()) < 64 * eps * scale
    # the plain convolution of the same filters does not conserve: what the test above would catch
    plain = cconv_apply(W, f, geo)
    assert float(plain.sum(0).abs().max()) > 1e-3 * float(plain.abs().sum(0).max())


def test_only_the_antisymmetric_part_of_the_filters_acts_and_learns():
    options = ConvOptions()
    inp, out = reference.ragged_scene(seed=19, n_inp=30, n_out=20)
    geo = cconv_geometry(inp, out, 0.6, radius_search(inp, out, 0.3), options)
    W, X = randn(4, 4, 4, 3, 2, seed=20).requires_grad_(), randn(4, 4, 4, 3, 2, seed=21)
    f, h = randn(len(inp), 3, seed=22), randn(len(out), 3, seed=23)
    y = cconv_apply_antisymmetric(W, f, h, geo, options)
    mirrored_symmetric = X + X.flip(0, 1, 2)
    torch.testing.assert_close(cconv_apply_antisymmetric(W.detach() + mirrored_symmetric, f, h, geo, options), y.detach())
    assert float(cconv_apply_antisymmetric(mirrored_symmetric, f, h, geo, options).abs().max()) < 1e-12
    y.square().sum().backward()
    torch.testing.assert_close(W.grad, -W.grad.flip(0, 1, 2))


def test_opcheck():
    options = ConvOptions()
    inp, out = reference.ragged_scene(seed=24, n_inp=30, n_out=20)
    nb = radius_search(inp, out, 0.35)
    geo = cconv_geometry(inp, out, 0.7, nb, options)
    args = (randn(4, 4, 4, 3, 2, seed=25).requires_grad_(), randn(len(inp), 3, seed=26).requires_grad_(),
            randn(len(out), 3, seed=27).requires_grad_(), geo.corner_index, geo.corner_weight.requires_grad_(),
            nb.index, nb.row_splits)
    torch.library.opcheck(torch.ops.lfcc.cconv_apply_antisymmetric.default, args)


@pytest.mark.parametrize("options, message", [
    (dataclasses.replace(ConvOptions(), interpolation="nearest"), "interpolation='nearest' is not supported"),
    (dataclasses.replace(ConvOptions(), normalize=True), "normalize=True is not supported"),
])
def test_options_that_break_the_cancellation_are_refused(options, message):
    inp, out = reference.ragged_scene(n_inp=30, n_out=20)
    geo = cconv_geometry(inp, out, 0.6, radius_search(inp, out, 0.3), options)
    with pytest.raises(ValueError, match=message):
        cconv_apply_antisymmetric(randn(4, 4, 4, 2, 2, seed=0), randn(len(inp), 2, seed=1), randn(len(out), 2, seed=2),
                                  geo, options)
    with pytest.raises(ValueError, match=message):
        ContinuousConv(2, 2, bias=False, antisymmetric=True, **dataclasses.asdict(options))


@pytest.mark.parametrize("kwargs, message", [({}, "bias=True is not supported"),
                                             ({"bias": False, "precision": "bf16"}, "precision='bf16' is not supported")])
def test_layer_refuses_a_bias_and_bf16(kwargs, message):
    with pytest.raises(ValueError, match=message):
        ContinuousConv(2, 2, extent=0.6, antisymmetric=True, **kwargs)


def test_layer_refuses_per_point_extents_and_missing_query_features():
    inp, out = reference.ragged_scene(n_inp=30, n_out=20)
    conv = ContinuousConv(2, 3, extent=0.6, bias=False, antisymmetric=True).double()
    f, h = randn(len(inp), 2, seed=1), randn(len(out), 2, seed=2)
    with pytest.raises(ValueError, match="pass out_features="):
        conv(f, inp, out)
    with pytest.raises(ValueError, match="one scalar extent"):
        conv(f, inp, out, extents=torch.full((len(out),), 0.6, dtype=F64), out_features=h)
    nb = radius_search(inp, out, 0.3)
    ref = reference.antisymmetric_conv(conv.kernel.detach(), f, h, inp, out, 0.6, reference.neighbour_lists(nb),
                                       conv.options)
    torch.testing.assert_close(conv(f, inp, out, out_features=h), ref, rtol=1e-10, atol=1e-12)


def test_op_refuses_query_features_of_the_wrong_shape():
    inp, out = reference.ragged_scene(n_inp=30, n_out=20)
    nb = radius_search(inp, out, 0.3)
    geo = cconv_geometry(inp, out, 0.6, nb, ConvOptions())
    W, f = randn(4, 4, 4, 2, 2, seed=0), randn(len(inp), 2, seed=1)
    with pytest.raises(RuntimeError, match=r"out_features must be \[Nq, Cin\]"):
        torch.ops.lfcc.cconv_apply_antisymmetric(W, f, f, geo.corner_index, geo.corner_weight, nb.index,
                                                 nb.row_splits)
