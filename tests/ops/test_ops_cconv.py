"""Continuous convolution: values against the slow reference, gradients by gradcheck."""
import dataclasses
import itertools
import sys

import pytest
import torch

from pipeline.ops import ContinuousConv, ConvOptions, Neighbors, _ext, cconv_apply, cconv_geometry, radius_search
import reference
from conftest import under_scalar_kernels
from pipeline.ops.options import INTERPOLATIONS, MAPPINGS

_ext.load()  # torch.ops.lfcc (panel_mm) before any test that calls it directly

F64 = torch.float64
ALL_OPTIONS = [ConvOptions((3, 4, 5), i, m, a, w, n)
               for i, m, a, w, n in itertools.product(INTERPOLATIONS, MAPPINGS, (True, False), ("poly6", "none"),
                                                      (False, True))]


@pytest.mark.parametrize("options", ALL_OPTIONS, ids=str)
def test_values_match_reference_for_every_option(options):
    inp, out = reference.ragged_scene()
    extent = 0.6
    nb = radius_search(inp, out, extent / 2)
    assert (nb.counts == 0).any() and nb.counts.max() > 3
    g = torch.Generator().manual_seed(2)
    W = torch.randn(*options.kernel_size, 2, 3, generator=g, dtype=F64)
    f = torch.randn(inp.shape[0], 2, generator=g, dtype=F64)
    ours = cconv_apply(W, f, cconv_geometry(inp, out, extent, nb, options))
    ref = reference.continuous_conv(W, f, inp, out, extent, reference.neighbour_lists(nb), options)
    torch.testing.assert_close(ours, ref, rtol=1e-10, atol=1e-12)
    vec = cconv_apply(W, f, cconv_geometry(inp, out, extent, nb, options, backend="torch"), backend="torch")
    torch.testing.assert_close(vec, ref, rtol=1e-10, atol=1e-12)


def test_per_query_extents_and_float32():
    inp, out = reference.ragged_scene(dtype=torch.float32)
    extents = torch.linspace(0.4, 0.8, out.shape[0])
    conv = ContinuousConv(2, 3, (4, 4, 4))
    f = torch.randn(inp.shape[0], 2)
    ours = conv(f, inp, out, extents=extents)
    nb = radius_search(inp, out, 0.4)
    lists = [[i for i in row if float(((inp[i] - out[q]) ** 2).sum()) <= (extents[q] / 2) ** 2]
             for q, row in enumerate(reference.neighbour_lists(nb))]
    ref = reference.continuous_conv(conv.kernel.detach().double(), f.double(), inp.double(), out.double(),
                                    extents.double(), lists, conv.options) + conv.bias.detach().double()
    torch.testing.assert_close(ours.double(), ref, rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("options", [o for o in ALL_OPTIONS if o.align_corners], ids=str)
def test_gradcheck_features_filters_positions_extents(options):
    inp0, out0 = reference.ragged_scene(seed=3, n_inp=14, n_out=9)
    nb = radius_search(inp0, out0, 0.35)
    g = torch.Generator().manual_seed(4)
    W = torch.randn(*options.kernel_size, 2, 2, generator=g, dtype=F64, requires_grad=True)
    f = torch.randn(inp0.shape[0], 2, generator=g, dtype=F64, requires_grad=True)
    inp, out = inp0.clone().requires_grad_(), out0.clone().requires_grad_()
    extents = torch.full((out0.shape[0],), 0.7, dtype=F64, requires_grad=True)

    def fn(W, f, inp, out, extents):
        return cconv_apply(W, f, cconv_geometry(inp, out, extents, nb, options))

    assert torch.autograd.gradcheck(fn, (W, f, inp, out, extents), eps=1e-6, atol=1e-6, rtol=1e-5)


@pytest.mark.parametrize("cin, cout", [(2, 3), (8, 2)], ids=["patch_gemm", "features_first"])
@pytest.mark.parametrize("options", [ConvOptions(), ConvOptions((2, 3, 4), "nearest", "identity", False, "none", True)],
                         ids=str)
def test_both_kernel_strategies_match_reference(cin, cout, options):
    inp0, out0 = reference.ragged_scene(seed=7, n_inp=14, n_out=9)
    nb = radius_search(inp0, out0, 0.35)
    g = torch.Generator().manual_seed(8)
    W = torch.randn(*options.kernel_size, cin, cout, generator=g, dtype=F64, requires_grad=True)
    f = torch.randn(inp0.shape[0], cin, generator=g, dtype=F64, requires_grad=True)
    inp, out = inp0.clone().requires_grad_(), out0.clone().requires_grad_()
    ref = reference.continuous_conv(W, f, inp0, out0, 0.7, reference.neighbour_lists(nb), options)
    torch.testing.assert_close(cconv_apply(W, f, cconv_geometry(inp0, out0, 0.7, nb, options)), ref)

    def fn(W, f, inp, out):
        return cconv_apply(W, f, cconv_geometry(inp, out, 0.7, nb, options))

    assert torch.autograd.gradcheck(fn, (W, f, inp, out), eps=1e-6, atol=1e-6, rtol=1e-5)


def test_gradients_match_autograd_through_reference():
    inp0, out0 = reference.ragged_scene(seed=5, n_inp=20, n_out=10)
    options = ConvOptions()
    nb = radius_search(inp0, out0, 0.3)
    W = torch.randn(4, 4, 4, 2, 2, dtype=F64)
    f = torch.randn(20, 2, dtype=F64)
    grads = []
    for impl in ("ours", "reference"):
        inp, out = inp0.clone().requires_grad_(), out0.clone().requires_grad_()
        Wr, fr = W.clone().requires_grad_(), f.clone().requires_grad_()
        if impl == "ours":
            y = cconv_apply(Wr, fr, cconv_geometry(inp, out, 0.6, nb, options))
        else:
            y = reference.continuous_conv(Wr, fr, inp, out, 0.6, reference.neighbour_lists(nb), options)
        (y * torch.arange(y.numel(), dtype=F64).view_as(y)).sum().backward()
        grads.append([inp.grad, out.grad, Wr.grad, fr.grad])
    for a, b in zip(*grads):
        torch.testing.assert_close(a, b, rtol=1e-9, atol=1e-11)


def apply_and_grads(filters, feats, geo):
    """cconv_apply's output and the gradients of its weighted sum for filters, features and corner weights."""
    W, f, cw = (t.detach().clone().requires_grad_() for t in (filters, feats, geo.corner_weight))
    y = cconv_apply(W, f, geo._replace(corner_weight=cw))
    (y * torch.linspace(-1, 1, y.numel(), dtype=y.dtype).view_as(y)).sum().backward()
    return [y.detach(), W.grad, f.grad, cw.grad]


# float32 layers whose Cout and taps*Cin are multiples of 16 run on csrc/cconv/panel_gemm.h's tiles where the
# CPU has AVX2, their rows of 64 and 96 channels sorted by tap (with 8 taps per pair, 1 (nearest), or zero
# weights (linear_border)) and those of 4 channels two taps per AVX2 FMA; n_out 7 and 101 leave partial register tiles and a
# partial last block; Cout 3 from 12 or 64 channels runs features first (its float32 gather in SSE)
@pytest.mark.parametrize("cin, cout, interpolation", [(8, 16, "linear"), (64, 64, "linear"), (96, 32, "linear"),
                                                      (64, 32, "nearest"), (96, 32, "linear_border"),
                                                      (4, 32, "linear"), (5, 16, "linear"), (64, 24, "linear"),
                                                      (64, 3, "linear"), (12, 3, "nearest")])
@pytest.mark.parametrize("n_out", [7, 101])
def test_float32_apply_and_its_gradients_match_float64(cin, cout, interpolation, n_out):
    assert_float32_apply_matches_float64(cin, cout, dataclasses.replace(ConvOptions(), interpolation=interpolation),
                                         n_out, seed=cin + n_out)


# Rows of 4 channels (and of 3, run as 4 with a zero channel) add a pair's two x-corners in one 8-wide FMA where
# their taps are adjacent, and one at a time where they are not: a corner clamped onto its neighbour's tap
# (linear) or outside the grid (linear_border, tap 0) -- both frequent without align_corners, where grid
# coordinates reach -0.5 and K - 0.5
@pytest.mark.parametrize("interpolation", ["linear", "linear_border", "nearest"])
@pytest.mark.parametrize("align_corners", [True, False])
@pytest.mark.parametrize("cin", [3, 4])
def test_four_channel_rows_match_float64_where_corners_are_clamped_or_outside(cin, interpolation, align_corners):
    options = dataclasses.replace(ConvOptions(), interpolation=interpolation, align_corners=align_corners)
    cidx = assert_float32_apply_matches_float64(cin, 32, options, n_out=101, seed=cin)
    if interpolation != "nearest" and not align_corners:
        assert bool((cidx[:, 1::2] != cidx[:, 0::2] + 1).any())


def assert_float32_apply_matches_float64(cin, cout, options, n_out, seed):
    """The float32 apply, its output and gradients, against float64 on the same geometry; returns its corner_index."""
    g = torch.Generator().manual_seed(seed)
    inp, out = torch.rand(300, 3, generator=g), torch.rand(n_out, 3, generator=g)
    geo = cconv_geometry(inp, out, 0.6, radius_search(inp, out, 0.3), options)
    filters = torch.randn(4, 4, 4, cin, cout, generator=g) * 0.1
    feats = torch.randn(300, cin, generator=g)
    geo64 = geo._replace(corner_weight=geo.corner_weight.double())
    for ours, exact in zip(apply_and_grads(filters, feats, geo), apply_and_grads(filters.double(), feats.double(), geo64)):
        assert ours.dtype == torch.float32
        torch.testing.assert_close(ours.double(), exact, rtol=1e-4, atol=1e-4 * float(exact.abs().max()))
    return geo.corner_index


@pytest.mark.skipif("avx2_fma" not in _ext.cpu_features(), reason="panel_gemm.h's tiles are AVX2 code")
@pytest.mark.parametrize("m, k, n", [(1, 1, 16), (5, 3, 16), (6, 257, 48), (13, 600, 32), (101, 40, 64)])
@pytest.mark.parametrize("transposed", [False, True], ids=["a", "a_t"])
def test_panel_gemm_matches_float64_and_keeps_each_rows_bits(m, k, n, transposed):
    """The kernel itself (lfcc::panel_mm): the AVX2 tiles and, where the CPU has AVX-512, those too."""
    g = torch.Generator().manual_seed(m * k)
    a = torch.randn(k, m, generator=g).t() if transposed else torch.randn(m, k, generator=g)
    b, c = torch.randn(k, n, generator=g), torch.randn(m, n, generator=g)
    exact = a.double() @ b.double()
    tol = dict(rtol=1e-5, atol=1e-5 * float(exact.abs().max()))
    torch.testing.assert_close(torch.ops.lfcc.panel_mm(a, b).double(), exact, **tol)
    torch.testing.assert_close(torch.ops.lfcc.panel_mm(a, b, c).double(), exact + c.double(), **tol)
    assert torch.equal(torch.ops.lfcc.panel_mm(a, b, c, avx512=False), torch.ops.lfcc.panel_mm(a, b, c))
    head = max(1, m // 2)  # a row's bits do not depend on the rows beside it (the chunked network's identity)
    assert torch.equal(torch.ops.lfcc.panel_mm(a[:head], b), torch.ops.lfcc.panel_mm(a, b)[:head])
    with pytest.raises(RuntimeError, match="N % 16 == 0"):
        torch.ops.lfcc.panel_mm(a, b[:, :15])


def has_avx512_bf16() -> bool:
    return {"avx2_fma", "avx512f", "avx512bf16"} <= set(_ext.cpu_features())


@pytest.mark.skipif(not has_avx512_bf16(), reason="lfcc::panel_mm_bf16 runs AVX512-BF16 instructions")
@pytest.mark.parametrize("m, k, n", [(1, 2, 16), (5, 4, 16), (13, 600, 48), (25, 6144, 64), (101, 40, 32)])
def test_bf16_panel_gemm_matches_float64_of_the_rounded_operands_and_keeps_each_rows_bits(m, k, n):
    """The bf16 kernel of the apply op's bf16 forward (CPUs without AMX): products of bf16 values are exact in
    fp32, so the error is that of fp32 sums alone."""
    g = torch.Generator().manual_seed(m * k)
    a, b = torch.randn(m, k, generator=g), torch.randn(k, n, generator=g)
    exact = a.bfloat16().double() @ b.bfloat16().double()
    ours = torch.ops.lfcc.panel_mm_bf16(a, b)
    assert ours.dtype == torch.float32
    torch.testing.assert_close(ours.double(), exact, rtol=1e-5, atol=1e-5 * float(exact.abs().max()))
    assert torch.equal(torch.ops.lfcc.panel_mm_bf16(a.bfloat16(), b), ours)  # a rounded to nearest even, as given
    padded = torch.empty(m, k + 32, dtype=torch.bfloat16)[:, :k].copy_(a)  # rows apart as the op's patch rows
    assert torch.equal(torch.ops.lfcc.panel_mm_bf16(padded, b), ours)
    head = max(1, m // 2)
    assert torch.equal(torch.ops.lfcc.panel_mm_bf16(a[:head], b), ours[:head])
    with pytest.raises(RuntimeError, match="K even"):
        torch.ops.lfcc.panel_mm_bf16(a[:, :1], b[:1])


@pytest.mark.skipif(not has_avx512_bf16(), reason="lfcc::panel_mm_bf16 runs AVX512-BF16 instructions")
def test_bf16_panel_gemm_rounds_b_to_nearest_even_as_torch_does():
    """b's packing (one 32-bit word per k-pair) against torch's rounding on values halfway between
    two bf16 values (either way), just off halfway, and across the exponent range. With a = the identity each
    output is one b value times 1 (exact), so the output is b as rounded."""
    g = torch.Generator().manual_seed(3)
    base = torch.randn(64, 48, generator=g).bfloat16().float()
    ulp = torch.ldexp(torch.ones_like(base), torch.frexp(base).exponent - 8)  # between bf16 neighbours at base
    b = torch.cat([base + ulp / 2, base - ulp / 2, base + ulp * 0.49, base + ulp * 0.51,
                   torch.randn(64, 48, generator=g) * 10.0 ** torch.randint(-30, 30, (64, 48), generator=g)])
    out = torch.ops.lfcc.panel_mm_bf16(torch.eye(b.shape[0]), b)
    assert torch.equal(out, b.bfloat16().float())


def hard_pairs_scene(seed=7):
    """float32 queries with random neighbours and pairs on the volume-preserving map's singular sets (centre,
    axes, |x| = |y|, 5/4 z^2 = x^2 + y^2, ties), on grid-cell boundaries and at the radius; per-query extents."""
    g = torch.Generator().manual_seed(seed)
    out = torch.rand(37, 3, generator=g)
    special = torch.tensor(list(SINGULAR.values()) + [[0.25, 0.0, 0.0], [0.0, 0.0, 0.125], [0.5, 0.0, 0.0],
                                                      [0.0, 0.3535534, 0.3535534], [0.125, 0.0, -0.25]])
    inp = torch.cat([torch.rand(200, 3, generator=g), out[:1] + special, out[1:2] - special, out[2:3] + 2 * special])
    extents = 1.0 + torch.rand(37, generator=g) * 0.2
    extents[:3] = 1.0
    return inp, out, extents


def geometries_under_every_option(inp, out, extents):
    """{options: (corner_weight, corner_index)} for the options geometry_avx2.h covers, float32."""
    result = {}
    for kernel, interpolation, align, window, normalize in itertools.product(
            [(4, 4, 4), (3, 5, 2)], ["linear", "linear_border"], [True, False], ["poly6", "none"], [False, True]):
        options = ConvOptions(kernel, interpolation, "ball_to_cube_volume_preserving", align, window, normalize)
        geo = cconv_geometry(inp, out, extents, radius_search(inp, out, 0.5), options)
        result[str(options)] = (geo.corner_weight, geo.corner_index)
    return result


def geometries_of_the_hard_pairs():
    return geometries_under_every_option(*hard_pairs_scene())


def test_float32_geometry_matches_float64_and_the_scalar_kernels_bits(tmp_path):
    """The float32 geometry runs eight pairs per AVX2 vector (csrc/cconv/geometry_avx2.h): the same bits as
    the scalar kernel (ATEN_CPU_CAPABILITY=default, in a subprocess), a pair's bits whatever its lane, and
    float64's values to float32 rounding."""
    inp, out, extents = hard_pairs_scene()
    ours = geometries_under_every_option(inp, out, extents)
    scalar = under_scalar_kernels(__file__, "geometries_of_the_hard_pairs", tmp_path / "scalar.pt")
    assert scalar.keys() == ours.keys()
    for key, (cw, cidx) in ours.items():
        assert torch.equal(cw, scalar[key][0]) and torch.equal(cidx, scalar[key][1]), key
    for skip in range(1, 9):  # the same queries from another start: every pair in another lane
        part = geometries_under_every_option(inp, out[skip:], extents[skip:])
        first = int(radius_search(inp, out, 0.5).row_splits[skip])
        for key, (cw, cidx) in part.items():
            assert torch.equal(cw, ours[key][0][first:]) and torch.equal(cidx, ours[key][1][first:]), (key, skip)
    nb = radius_search(inp, out, 0.5)
    for options in {ConvOptions(k, i, "ball_to_cube_volume_preserving", a, w, n) for k, i, a, w, n in
                    itertools.product([(4, 4, 4)], ["linear", "linear_border"], [True, False], ["poly6"], [True])}:
        dense = [torch.zeros(nb.index.numel(), 64, dtype=F64).scatter_add_(1, geo.corner_index.long(),
                                                                            geo.corner_weight.double())
                 for geo in (cconv_geometry(inp, out, extents, nb, options),
                             cconv_geometry(inp.double(), out.double(), extents.double(), nb, options))]
        torch.testing.assert_close(dense[0], dense[1], rtol=0, atol=2e-6)


# float32 extents where a window 1 - 4 |d|^2 (1/e)^2 with a rounded 1/e left ~1e-22 at |d| = R
BOUNDARY_EXTENTS = [0.04, 0.09, 0.18, 0.21, 0.36]
WINDOW_ONLY = ConvOptions((1, 1, 1), "linear", "ball_to_cube_volume_preserving", True, "poly6", False)


def conv_and_grads(impl, W, f, inp, out, extents, nb, options):
    """Output and the gradients of its weighted sum with respect to W, f, inp, out, extents."""
    leaves = [torch.as_tensor(t).detach().clone().requires_grad_() for t in (W, f, inp, out, extents)]
    if impl == "reference":
        y = reference.continuous_conv(*leaves, reference.neighbour_lists(nb), options)
    else:
        geometry = cconv_geometry(*leaves[2:], nb, options, backend=impl)
        y = cconv_apply(*leaves[:2], geometry, backend=impl)
    (y * torch.arange(1, y.numel() + 1, dtype=y.dtype).view_as(y)).sum().backward()
    return y.detach(), [t.grad for t in leaves]


def points_at_radius(extent):
    """A query at the origin and six float32 input points at exactly R = extent / 2 along the axes."""
    R = torch.tensor(extent, dtype=torch.float32) / 2
    return torch.cat([torch.eye(3), -torch.eye(3)]) * R, torch.zeros(1, 3)


@pytest.mark.parametrize("impl", ["compiled", "torch", "reference"])
@pytest.mark.parametrize("extent", BOUNDARY_EXTENTS)
def test_poly6_window_is_zero_at_the_radius(extent, impl):
    """All neighbours at R: psi = 0, so normalize leaves the zero sum (Open3D: 0), not their average."""
    inp, out = points_at_radius(extent)
    nb = radius_search(inp, out, extent / 2)
    assert nb.counts.tolist() == [6]
    options = dataclasses.replace(WINDOW_ONLY, normalize=True)
    y, grads = conv_and_grads(impl, torch.ones(1, 1, 1, 1, 1), torch.ones(6, 1), inp, out, torch.tensor(extent), nb,
                              options)
    assert torch.equal(y, torch.zeros(1, 1))
    for grad in grads:
        assert torch.equal(grad, torch.zeros_like(grad))


@pytest.mark.parametrize("impl", ["compiled", "torch", "reference"])
@pytest.mark.parametrize("extent", BOUNDARY_EXTENTS)
def test_neighbours_at_the_radius_change_no_value_or_gradient(extent, impl):
    at_radius, out = points_at_radius(extent)
    inner = torch.tensor([[0.3, -0.2, 0.25]]) * extent
    g = torch.Generator().manual_seed(9)
    W = torch.randn(4, 4, 4, 2, 3, generator=g)
    f = torch.randn(7, 2, generator=g)
    options = ConvOptions(normalize=True)
    results = []
    for inp, feats in ((torch.cat([inner, at_radius]), f), (inner, f[:1])):
        nb = radius_search(inp, out, extent / 2)
        results.append(conv_and_grads(impl, W, feats, inp, out, torch.tensor(extent), nb, options))
    (y, grads), (y_inner, grads_inner) = results
    torch.testing.assert_close(y, y_inner, rtol=1e-6, atol=0)
    W_grad, f_grad, inp_grad, out_grad, extent_grad = grads
    for with_boundary, alone in zip((W_grad, f_grad[:1], inp_grad[:1], out_grad, extent_grad), grads_inner):
        torch.testing.assert_close(with_boundary, alone, rtol=1e-6, atol=1e-9)
    assert torch.equal(f_grad[1:], torch.zeros(6, 2)) and torch.equal(inp_grad[1:], torch.zeros(6, 3))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_window_compiled_equals_torch_exactly_near_the_radius(dtype):
    """Pairs on the sphere |d| = R and one ulp in and out: the same window bit for bit, 0 where |d|^2 = R^2."""
    g = torch.Generator().manual_seed(12)
    out = torch.rand(100, 3, generator=g, dtype=dtype)
    extent = torch.tensor(0.09, dtype=dtype)
    dirs = torch.nn.functional.normalize(torch.randn(100, 3, generator=g, dtype=dtype), dim=1)
    on_sphere = out + extent / 2 * dirs
    inp = torch.cat([on_sphere, torch.nextafter(on_sphere, out), torch.nextafter(on_sphere, 2 * on_sphere - out)])
    nb = radius_search(inp, out, float(extent) / 2)
    W, f = torch.ones(1, 1, 1, 1, 1, dtype=dtype), torch.ones(300, 1, dtype=dtype)
    (y, grads), (y_torch, grads_torch) = [conv_and_grads(impl, W, f, inp, out, extent, nb, WINDOW_ONLY)
                                          for impl in ("compiled", "torch")]
    window = cconv_geometry(inp, out, extent, nb, WINDOW_ONLY).corner_weight[:, 0]
    assert torch.equal(window, cconv_geometry(inp, out, extent, nb, WINDOW_ONLY, backend="torch").corner_weight[:, 0])
    near = window[nb.index % 100 == nb.rows]  # a query's own points
    assert (near == 0).any() and (near > 0).any() and float(near.max()) < 1e-12
    torch.testing.assert_close(y, y_torch, rtol=1e-12, atol=0)
    for a, b in zip(grads, grads_torch):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=0)


SINGULAR = {  # offsets of the input point from the query, in exactly representable values
    "centre": [0.0, 0.0, 0.0], "z_axis": [0.0, 0.0, 0.25], "z_axis_down": [0.0, 0.0, -0.25],
    "x_axis": [0.25, 0.0, 0.0], "y_axis": [0.0, -0.125, 0.0], "diagonal_xy": [0.125, 0.125, 0.0625],
    "anti_diagonal": [-0.125, 0.125, 0.03125], "cone_5z2_eq_4r2": [0.125, 0.0625, 0.125],
    "three_way_tie": [0.125, 0.125, 0.125], "tie_xz": [0.125, 0.03125, -0.125],
}


@pytest.mark.parametrize("mapping", MAPPINGS)
@pytest.mark.parametrize("where", SINGULAR)
def test_mapping_singular_points_stay_finite_and_exact(mapping, where):
    query = torch.tensor([[0.25, 0.5, 0.125]], dtype=F64)
    inp = (query + torch.tensor([SINGULAR[where]], dtype=F64)).requires_grad_()
    out = query.clone().requires_grad_()
    nb = radius_search(inp.detach(), out.detach(), 0.5)
    assert nb.index.numel() == 1
    options = ConvOptions((4, 4, 4), "linear", mapping, True, "poly6", False)
    W = torch.randn(4, 4, 4, 1, 1, generator=torch.Generator().manual_seed(6), dtype=F64)
    f = torch.ones(1, 1, dtype=F64)

    def fn(inp, out):
        return cconv_apply(W, f, cconv_geometry(inp, out, 1.0, nb, options))

    y = fn(inp, out)
    y.sum().backward()
    assert torch.isfinite(y).all() and torch.isfinite(inp.grad).all() and torch.isfinite(out.grad).all()
    # Central differences across a kink err by O(eps): small steps, except at the centre
    # and on the z axis, where steps under ~5e-7 fall inside Open3D's 1e-12 cut-offs.
    eps = 1e-6 if where in ("centre", "z_axis", "z_axis_down") else 1e-8
    assert torch.autograd.gradcheck(fn, (inp, out), eps=eps, atol=1e-6, rtol=1e-5)


def test_dense_special_case_equals_conv3d():
    """Identity mapping + nearest taps on an integer grid is an ordinary 3x3x3 convolution."""
    G, cin, cout = 5, 2, 3
    grid = torch.stack(torch.meshgrid(*[torch.arange(G, dtype=F64)] * 3, indexing="ij"), -1).reshape(-1, 3)
    pos = grid[:, [2, 1, 0]]  # (x, y, z) with z slowest: row-major [z, y, x] volume order
    feats = torch.randn(G ** 3, cin, dtype=F64)
    W = torch.randn(3, 3, 3, cin, cout, dtype=F64)
    # the 3x3x3 block of grid neighbours of every point (Chebyshev distance <= 1)
    cheb = (pos[None, :, :] - pos[:, None, :]).abs().amax(-1)
    rows, cols = torch.nonzero(cheb <= 1, as_tuple=True)
    counts = torch.bincount(rows, minlength=G ** 3)
    nb = Neighbors(torch.cat([counts.new_zeros(1), counts.cumsum(0)]), cols, ((pos[cols] - pos[rows]) ** 2).sum(1))
    options = ConvOptions((3, 3, 3), "nearest", "identity", False, "none", False)
    ours = cconv_apply(W, feats, cconv_geometry(pos, pos, 3.0, nb, options))
    volume = feats.T.reshape(1, cin, G, G, G)
    dense = torch.nn.functional.conv3d(volume, W.permute(4, 3, 0, 1, 2), padding=1)
    torch.testing.assert_close(ours, dense.reshape(cout, -1).T)


def test_zero_neighbours_and_empty_sets_give_empty_or_zero_results():
    options = ConvOptions()
    W = torch.randn(4, 4, 4, 2, 3)
    inp, far = torch.rand(10, 3), torch.rand(4, 3) + 10
    nb = radius_search(inp, far, 0.1)
    assert torch.equal(cconv_apply(W, torch.randn(10, 2), cconv_geometry(inp, far, 0.2, nb, options)),
                       torch.zeros(4, 3))
    empty = torch.zeros(0, 3)
    nb = radius_search(empty, far, 0.1)
    assert torch.equal(cconv_apply(W, torch.zeros(0, 2), cconv_geometry(empty, far, 0.2, nb, options)),
                       torch.zeros(4, 3))
    nb = radius_search(inp, empty, 0.1)
    assert cconv_apply(W, torch.randn(10, 2), cconv_geometry(inp, empty, 0.2, nb, options)).shape == (0, 3)


def test_shared_geometry_equals_per_layer_search():
    inp, out = reference.ragged_scene(dtype=torch.float32)
    conv = ContinuousConv(2, 4, extent=0.5)
    f = torch.randn(inp.shape[0], 2)
    geometry = cconv_geometry(inp, out, 0.5, radius_search(inp, out, 0.25), conv.options)
    torch.testing.assert_close(conv(f, inp, out), conv(f, inp, out, geometry=geometry))


@pytest.mark.parametrize("bad, message", [
    (dict(features=torch.zeros(40, 5)), "inp_features must be"),
    (dict(features=torch.zeros(40, 2, dtype=F64)), "one dtype"),
    (dict(filters=torch.zeros(4, 4, 2, 3)), "kz, ky, kx, Cin, Cout"),
    (dict(extents=-1.0), "positive"),
    (dict(extents=torch.ones(3)), "one value per output point"),
])
def test_bad_input_is_rejected_clearly(bad, message):
    inp, out = reference.ragged_scene(dtype=torch.float32)
    nb = radius_search(inp, out, 0.3)
    args = dict(filters=torch.zeros(4, 4, 4, 2, 3), features=torch.zeros(40, 2), extents=0.6)
    args.update(bad)
    with pytest.raises((ValueError, TypeError), match=message):
        geometry = cconv_geometry(inp, out, args["extents"], nb, ConvOptions())
        cconv_apply(args["filters"], args["features"], geometry)


def test_bad_options_and_neighbour_lists_are_rejected():
    with pytest.raises(ValueError, match="interpolation=.cubic. is not allowed"):
        ConvOptions(interpolation="cubic")
    inp, out = reference.ragged_scene(dtype=torch.float32)
    nb = radius_search(inp, out, 0.3)
    broken = Neighbors(nb.row_splits, nb.index + 1000, nb.sqdist)
    with pytest.raises(ValueError, match="out of range"):
        cconv_geometry(inp, out, 0.6, broken, ConvOptions())
    with pytest.raises(RuntimeError, match="out of range"):  # the op itself checks too, never reads past
        torch.ops.lfcc.cconv_geometry(inp, out, torch.tensor(0.6), broken.index, broken.row_splits, [4, 4, 4],
                                      "linear", "ball_to_cube_volume_preserving", True, "poly6", False)


@pytest.mark.parametrize("backend", ["compiled", "torch"])
def test_a_geometry_applied_to_fewer_features_than_it_refers_to_is_rejected(backend):
    inp, out = reference.ragged_scene(dtype=torch.float32)
    geometry = cconv_geometry(inp, out, 0.6, radius_search(inp, out, 0.3), ConvOptions())
    too_few = torch.zeros(int(geometry.neighbors.index.max()), 2)  # the largest index is one past its end
    with pytest.raises((ValueError, RuntimeError), match="out of range|more input points"):
        cconv_apply(torch.zeros(4, 4, 4, 2, 3), too_few, geometry, backend=backend)


def test_opcheck_passes_for_every_op():
    inp, out = reference.ragged_scene(n_inp=12, n_out=6)
    nb = radius_search(inp, out, 0.4)
    args = (inp.clone().requires_grad_(), out.clone().requires_grad_(), torch.tensor(0.8, dtype=F64), nb.index,
            nb.row_splits, [4, 4, 4], "linear", "ball_to_cube_volume_preserving", True, "poly6", False)
    torch.library.opcheck(torch.ops.lfcc.cconv_geometry.default, args)
    cw, cidx = torch.ops.lfcc.cconv_geometry(*[a.detach() if isinstance(a, torch.Tensor) else a for a in args])
    apply_args = (torch.randn(4, 4, 4, 2, 3, dtype=F64, requires_grad=True),
                  torch.randn(12, 2, dtype=F64, requires_grad=True), cidx, cw.requires_grad_(), nb.index,
                  nb.row_splits)
    torch.library.opcheck(torch.ops.lfcc.cconv_apply.default, apply_args)
    if "avx2_fma" in _ext.cpu_features():
        torch.library.opcheck(torch.ops.lfcc.panel_mm.default, (torch.randn(7, 5), torch.randn(5, 16)),
                              test_utils=("test_schema", "test_faketensor"))
    if has_avx512_bf16():
        torch.library.opcheck(torch.ops.lfcc.panel_mm_bf16.default, (torch.randn(7, 6), torch.randn(6, 16)),
                              test_utils=("test_schema", "test_faketensor"))
    torch.library.opcheck(torch.ops.lfcc.radius_search.default, (inp, out, 0.4, True),
                          test_utils=("test_schema", "test_faketensor", "test_autograd_registration"))


def test_missing_build_names_the_fix(monkeypatch):
    monkeypatch.setitem(sys.modules, "pipeline._C", None)
    with pytest.raises(_ext.ExtensionMissingError, match="make setup"):
        _ext.load.__wrapped__()
