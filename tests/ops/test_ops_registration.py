"""The compiled ops' registrations (pipeline/ops/registration.py): opcheck over sample inputs (schema,
fake kernels, autograd registration, AOT dispatch), and fake kernels that refuse what the compiled
kernels refuse."""
import pytest
import torch
from torch._subclasses.fake_tensor import FakeTensorMode

from pipeline.ops import ConvOptions, _ext, cconv_geometry, radius_search

_ext.load()
OPS = torch.ops.lfcc
OPTIONS = [ConvOptions(), ConvOptions((3, 2, 4), "nearest", "identity", False, "none", True),
           ConvOptions((2, 2, 2), "linear_border", "ball_to_cube_radial", True, "poly6", False)]


def sample(options: ConvOptions, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    inp = torch.rand(30, 3, generator=g, dtype=torch.float64)
    out = torch.rand(20, 3, generator=g, dtype=torch.float64)
    nb = radius_search(inp, out, 0.35)
    extents = torch.tensor(0.7, dtype=torch.float64)
    geometry = (inp, out, extents, nb.index, nb.row_splits, list(options.kernel_size), options.interpolation,
                options.mapping, options.align_corners, options.window, options.normalize)
    return inp, out, nb, geometry


def test_opcheck_radius_search():
    inp, out, _, _ = sample(ConvOptions())
    torch.library.opcheck(OPS.radius_search.default, (inp, out, 0.35, True),
                          test_utils=("test_schema", "test_faketensor"))


@pytest.mark.parametrize("options", OPTIONS, ids=lambda o: f"{o.interpolation}-{o.mapping}-{o.window}")
def test_opcheck_geometry_and_apply(options):
    inp, out, nb, geometry = sample(options)
    torch.library.opcheck(OPS.cconv_geometry.default, (inp.requires_grad_(), out.requires_grad_(), *geometry[2:]))
    corner_weight, corner_index = OPS.cconv_geometry(*geometry)
    cin, cout = 3, 2
    filters = torch.rand(*options.kernel_size, cin, cout, dtype=torch.float64, requires_grad=True)
    feats = torch.rand(len(inp), cin, dtype=torch.float64, requires_grad=True)
    torch.library.opcheck(OPS.cconv_apply.default, (filters, feats, corner_index, corner_weight.requires_grad_(),
                                                    nb.index, nb.row_splits))


@pytest.mark.parametrize("broken, message", [
    (lambda g: (g[0][:, :2], *g[1:]), r"inp_positions must be \[N, 3\]"),
    (lambda g: (g[0], g[1].float(), *g[2:]), "positions and extents must share one dtype"),
    (lambda g: (*g[:3], g[3].int(), *g[4:]), "neighbors_index must be a 1-D int64 tensor"),
    (lambda g: (*g[:4], g[4][:-1], *g[5:]), "neighbors_row_splits must be a 1-D int64 tensor of length"),
    (lambda g: (*g[:5], [4, 4], *g[6:]), r"kernel_size must be \(kz, ky, kx\), got 2 values"),
    (lambda g: (*g[:6], "cubic", *g[7:]), "interpolation must be linear, linear_border or nearest, got 'cubic'"),
    (lambda g: (*g[:9], "hann", *g[10:]), "window must be poly6 or none, got 'hann'"),
])
def test_fake_geometry_refuses_what_the_kernel_refuses(broken, message):
    _, _, _, geometry = sample(ConvOptions())
    with pytest.raises(RuntimeError, match=message):  # the compiled kernel refuses it too
        OPS.cconv_geometry(*broken(geometry))
    with FakeTensorMode(allow_non_fake_inputs=True) as mode:
        fake = [mode.from_tensor(a) if isinstance(a, torch.Tensor) else a for a in broken(geometry)]
        with pytest.raises(RuntimeError, match=message):
            OPS.cconv_geometry(*fake)


def test_fake_apply_refuses_mismatched_features():
    _, _, nb, geometry = sample(ConvOptions())
    corner_weight, corner_index = OPS.cconv_geometry(*geometry)
    filters = torch.rand(4, 4, 4, 3, 2, dtype=torch.float64)
    with FakeTensorMode() as mode:
        args = [mode.from_tensor(t) for t in (filters, torch.rand(30, 5, dtype=torch.float64), corner_index,
                                              corner_weight, nb.index, nb.row_splits)]
        with pytest.raises(RuntimeError, match=r"inp_features must be \[Nin, Cin\] with Cin = filters.shape\[3\] = 3"):
            OPS.cconv_apply(*args)
    assert cconv_geometry(geometry[0], geometry[1], 0.7, nb).corner_weight.shape == corner_weight.shape
