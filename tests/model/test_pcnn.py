"""The PCNN baseline convolution against a loop over its neighbour pairs, and as the network's layers."""
import pytest
import torch

from pipeline.config import ModelConfig
from pipeline.model import pcnn
from pipeline.model.factory import build_model
from pipeline.ops import radius_search

EXTENT = 0.6


def looped(conv: pcnn.PCNNConv, feats, inp, out) -> torch.Tensor:
    """out[q] = W_lin vec(sum_p a_p f_p MLP(d_p / R)^T) + b, pair by pair; a_p = (1 - |d_p / R|^2)^3."""
    R = EXTENT / 2
    rows = []
    for q in range(len(out)):
        acc = torch.zeros(conv.in_channels, conv.hidden, dtype=feats.dtype)
        for p in range(len(inp)):
            if p == q:  # the layer searches with ignore_query_point
                continue
            d = (inp[p] - out[q]) / R
            if float(d.square().sum()) > 1:
                continue
            a = max(0.0, 1 - float(d.square().sum())) ** 3 if conv.window else 1.0
            acc += a * torch.outer(feats[p], conv.mlp(d))
        rows.append(conv.linear(acc.reshape(-1)))
    return torch.stack(rows)


@pytest.mark.parametrize("window", [True, False])
def test_pcnn_conv_is_its_formula(window):
    torch.manual_seed(0)
    conv = pcnn.PCNNConv(3, 4, EXTENT, hidden=5, window=window).double()
    pts = torch.rand(40, 3, dtype=torch.float64)
    feats = torch.rand(40, 3, dtype=torch.float64)
    with torch.no_grad():
        torch.testing.assert_close(conv(feats, pts, pts), looped(conv, feats, pts, pts))


def test_chunks_and_shared_neighbours_change_nothing(monkeypatch):
    torch.manual_seed(1)
    conv = pcnn.PCNNConv(4, 2, EXTENT, hidden=3)
    pts, feats = torch.rand(60, 3), torch.rand(60, 4)
    whole = conv(feats, pts, pts)
    shared = conv(feats, pts, pts, neighbors=radius_search(pts, pts, EXTENT / 2, ignore_query_point=True))
    monkeypatch.setattr(pcnn, "_ELEMENTS_PER_CHUNK", 7 * 4 * 3)  # 7 pairs a chunk
    torch.testing.assert_close(conv(feats, pts, pts), whole)
    torch.testing.assert_close(shared, whole)


def test_pcnn_network_trains_its_mlps_through_positions():
    net = build_model(ModelConfig(name="pcnn", channels=[4, 4, 4, 3], pcnn_hidden=4))
    assert all(isinstance(getattr(net, n), pcnn.PCNNConv) for n in ("conv0_fluid", "conv0_obstacle", "conv3"))
    pos = (torch.rand(50, 3) * 0.3).requires_grad_()
    box = torch.rand(30, 3) * 0.3
    out = net(pos, torch.rand(50, 3), box, torch.nn.functional.normalize(torch.rand(30, 3), dim=1))
    assert out.shape == (50, 3)
    out.square().sum().backward()
    assert pos.grad.abs().sum() > 0 and net.conv1.mlp[0].weight.grad.abs().sum() > 0
