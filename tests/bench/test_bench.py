"""`lfcc bench` pieces: timing in turns, the bench scene, the network's layer inputs, one row of ops
timings, the training iteration, the data loader rows, the tables; and our network against the same
network on Open3D's ops where Open3D is installed."""
import math

import pytest
import torch
from hydra import compose, initialize_config_dir

from pipeline import config, timing
from pipeline.bench import ops, train
from pipeline.model.cconv_net import CConvNet
from pipeline.ops import ConvOptions, cconv, cconv_apply, cconv_geometry, radius_search
from pipeline.paths import CONF_DIR

config.register()


def test_compared_functions_are_timed_in_turns_with_the_order_rotated(monkeypatch):
    clock, calls = [0.0], []

    def takes(name, seconds):  # advances a fake clock: the medians are known
        def fn():
            calls.append(name)
            clock[0] += seconds
        return fn

    monkeypatch.setattr(timing.time, "perf_counter", lambda: clock[0])
    medians = timing.interleaved_medians_ms({"a": takes("a", 0.002), "b": takes("b", 0.005)}, repeats=3, warmup=1)
    assert medians == pytest.approx({"a": 2.0, "b": 5.0})
    assert calls == ["a", "b", "a", "b", "b", "a", "a", "b"]  # warm-up, then one of each per repeat, rotated


def test_bench_scene_is_a_fluid_lattice_between_walls_that_touch_it():
    pos, vel, box, normals = ops.bench_scene(100)
    assert pos.shape == vel.shape == (100, 3) and box.shape == normals.shape and len(box) > 100
    torch.testing.assert_close(normals.norm(dim=1), torch.ones(len(box)))
    lo, hi = pos.min(0).values, pos.max(0).values
    assert box[:, 1].min() == pytest.approx(float(lo[1]) - 0.025) and box[:, 1].max() <= float(hi[1]) + 0.025
    assert (box[:, 0].min(), box[:, 0].max()) == pytest.approx((float(lo[0]) - 0.025, float(hi[0]) + 0.025))
    side = math.ceil(100 ** (1 / 3))
    assert float((hi - lo).max()) == pytest.approx((side - 1) * ops.SPACING, abs=0.5 * ops.SPACING)
    torch.testing.assert_close(ops.bench_scene(100)[0], pos)  # seeded: every run times the same scene


def test_layer_inputs_are_what_the_forward_gives_each_convolution():
    torch.manual_seed(0)
    net = CConvNet().eval()
    pos, vel, box, normals = ops.bench_scene(60)
    inputs = ops.layer_inputs(net, pos, vel, box, normals)
    assert list(inputs) == list(ops.LAYERS)
    feats, inp, geometry = inputs["conv3"]
    with torch.no_grad():
        rebuilt = (net.conv3(feats, inp, pos, geometry=geometry) + net.dense3(feats)) / 128
        torch.testing.assert_close(rebuilt, net(pos, vel, box, normals))
    assert inputs["conv0_obstacle"][0] is normals and inputs["conv0_obstacle"][1] is box
    assert inputs["conv1"][0].shape == (60, 3 * net.config.channels[0])
    assert not any(getattr(net, name)._forward_pre_hooks for name in ops.LAYERS)  # the hooks are gone afterwards


@pytest.mark.parametrize("native_bf16", [True, False])
def test_one_ops_row_times_every_layer_and_path(monkeypatch, native_bf16):
    # True: the bf16 kernels run (emulated where the CPU lacks bf16: same rounding); False: bf16 is the fallback
    monkeypatch.setattr(ops, "bf16_supported", lambda: native_bf16)
    monkeypatch.setattr(cconv, "bf16_supported", lambda: native_bf16)
    row = ops.bench_size(40, repeats=1, warmup=0, with_open3d=False, with_reference=True)
    assert row["fluid"] == 40 and row["fluid_neighbors_mean"] > 0 and row["boundary_neighbors_mean"] > 0
    assert set(row["search_ms"]) == {"ours", "torch"}
    assert set(row["frame_forward_ms"]) == {"ours", "torch"} | ({"ours_bf16"} if native_bf16 else set())
    assert set(row["gemm_floor_ms"]) == set(ops.precisions()) and all(v > 0 for v in row["gemm_floor_ms"].values())
    assert row["bf16_native"] is native_bf16 and ("bf16_max_diff_rel" in row) is native_bf16
    assert 0 <= row.get("bf16_max_diff_rel", 0) < 1e-2
    assert set(row["frame_fwd_bwd_ms"]) == {"ours", "ours_with_position_grads", "ours_antisymmetric",
                                            "ours_antisymmetric_walls"}
    assert set(row["layers"]) == set(ops.LAYERS) and row["layers"]["conv1"]["shape"] == "96->64"
    assert all(v > 0 for d in (row["search_ms"], row["frame_forward_ms"]) for v in d.values())
    table = ops.markdown([row])
    frames = table.splitlines()[2]
    fb = row["frame_fwd_bwd_ms"]
    anti = " / ".join(f"{fb[f'ours_{conv}'] / fb['ours_with_position_grads']:.3f}"
                      for conv in ("antisymmetric", "antisymmetric_walls"))
    assert frames.startswith(f"| 40 | {row['boundary']} | ") and frames.endswith(f"| – | – | – | {anti} |")  # no O3D
    assert f"{row['search_ms']['ours']:.1f} / – / {row['search_ms']['torch']:.1f}" in frames
    assert table.count("| 40 | conv") == len(ops.LAYERS)
    floors = table.split("\n\n")[1].splitlines()[2]
    fwd, floor = row["frame_forward_ms"], row["gemm_floor_ms"]
    if native_bf16:
        assert floors.startswith(f"| 40 | {fwd['ours']:.1f} / {fwd['ours_bf16']:.1f} | yes | – | ")
        assert floors.endswith(f"| {fwd['ours'] / floor['fp32']:.2f} / {fwd['ours_bf16'] / floor['bf16']:.2f} |")
    else:
        assert floors == (f"| 40 | {fwd['ours']:.1f} / – | no (not timed) | – | – | {floor['fp32']:.1f} / – | "
                          f"{fwd['ours'] / floor['fp32']:.2f} / – |")
    assert ops.ratio(row, "search_ms") is None  # no Open3D column: no ratio


def test_a_scale_row_is_one_frame_in_a_fresh_process_with_its_peak_memory():
    row = ops.scale_row(70, "fp32", 30, repeats=1, warmup=0)
    assert (row["fluid"], row["precision"]) == (70, "fp32") and row["forward_ms"] > 0
    assert row["peak_rss_mib"] >= row["rss_before_mib"] > 0


def test_the_scale_table_fits_growth_per_precision(monkeypatch):
    def fake_row(n, precision, chunk, repeats, warmup):  # t = 2 N^1.5, rss = 100 N^0.5; one size failed
        if n == 4000 and precision == "bf16":
            return {"fluid": n, "precision": precision, "error": "exit -9: "}
        return {"fluid": n, "boundary": n // 2, "precision": precision, "forward_ms": 2 * n ** 1.5,
                "rss_before_mib": 50.0, "peak_rss_mib": 100 * n ** 0.5}
    monkeypatch.setattr(ops, "scale_row", fake_row)
    monkeypatch.setattr(ops, "bf16_supported", lambda: True)
    result = ops.scale([1000, 4000, 16000], 1, 0, 2000)
    assert result["fits"]["fp32"]["time"]["exponent"] == pytest.approx(1.5)
    assert result["fits"]["fp32"]["peak_rss"]["exponent"] == pytest.approx(0.5)
    assert result["fits"]["bf16"]["time"]["coefficient"] == pytest.approx(2.0)  # from the sizes that ran
    table = ops.scale_markdown(result)
    assert f"| 4000 | 2000 | {2 * 4000 ** 1.5:.1f} / failed | {100 * 4000 ** 0.5:.0f} / failed | 50 |" in table
    assert "fp32: time ~ N^1.50, peak RSS ~ N^0.50" in table and "above 2000 fluid particles run chunked" in table


def test_without_native_bf16_no_bf16_floor_or_scale_rows_are_timed(monkeypatch):
    monkeypatch.setattr(ops, "bf16_supported", lambda: False)  # the bf16 network would be the fp32 fallback
    asked = []
    monkeypatch.setattr(ops, "scale_row", lambda n, p, *a: asked.append(p) or
                        {"fluid": n, "boundary": 1, "precision": p, "forward_ms": 1.0 * n, "rss_before_mib": 1.0,
                         "peak_rss_mib": 2.0})
    assert ops.scale([100, 200], 1, 0, 0)["fits"].keys() == {"fp32"} and asked == ["fp32", "fp32"]
    net = CConvNet()
    assert set(ops.gemm_floor_ms(net, 20, lambda fn: 1.0)) == {"fp32"}


def test_training_iteration_takes_an_adam_step_on_the_paper_loss():
    clip = train.bench_clip(30, 1 / 50)
    torch.testing.assert_close(clip["pos1"], clip["pos0"] + clip["vel0"] / 50
                               + 0.5 * torch.tensor([0.0, -9.81, 0.0]) / 50 ** 2)
    net = CConvNet()
    before = [p.detach().clone() for p in net.parameters()]
    train.iteration(net, clip, position_gradients=True)()
    assert any(not torch.equal(a, b) for a, b in zip(before, net.parameters()))
    row = {"fluid": 30, "boundary": 10, "threads": 1, "ours_it_per_s": 4.0, "ours_no_position_grads_it_per_s": 5.0,
           "open3d_it_per_s": 2.0}
    assert "| 30 | 10 | 1 | 4.00 | 5.00 | 2.00 | 2.00 |" in train.markdown([row])


def test_the_loader_rows_train_on_the_store_through_the_training_batches(tiny_data, tmp_path, capsys):
    _, store = tiny_data
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose(config_name="bench", overrides=[f"dataset.store={store.path}", "bench.loader_batches=[2]",
                                                      "bench.loader_workers=[0,2]", "bench.loader_iterations=1",
                                                      "bench.warmup=0"])
    rows = train.loader_rows(cfg)
    assert [(r["batch"], r["workers"], r["iterations"]) for r in rows] == [(2, 0, 1), (2, 2, 1)]
    assert all(r["it_per_s"] > 0 and 0 <= r["data_wait_fraction"] <= 1 for r in rows)
    assert train.loader_markdown(rows).splitlines()[3].startswith("| 2 | 2 | cpu | ")
    cfg.dataset.store = str(tmp_path / "none.zarr")
    assert train.loader_rows(cfg) == [] and "data loader part is skipped" in capsys.readouterr().out


def test_our_network_matches_the_same_network_on_open3d():
    pytest.importorskip("open3d.ml.torch", reason="Open3D is not installed: nothing to compare our ops with")
    torch.manual_seed(0)
    net = CConvNet().eval()
    pos, vel, box, normals = ops.bench_scene(500)
    o3d = ops.open3d_network(net)
    with torch.no_grad():
        ours, theirs = net(pos, vel, box, normals), o3d(pos, vel, box, normals)
    assert float((ours - theirs).abs().max()) < 1e-5 * max(1.0, float(ours.abs().max()))


class FakeML3D:
    """Open3D's ml.torch layers as the bench calls them (their keywords), computed by our ops: holds the
    Open3D variant's wiring (weights copied, CConvNet's forward, layers searching for themselves)."""

    class layers:
        class ContinuousConv(torch.nn.Module):
            def __init__(self, in_channels, filters, kernel_size, align_corners, coordinate_mapping, interpolation,
                         normalize, radius_search_ignore_query_points, window_function):
                super().__init__()
                self.kernel = torch.nn.Parameter(torch.zeros(*kernel_size, in_channels, filters))
                self.bias = torch.nn.Parameter(torch.zeros(filters))
                self.options = ConvOptions(tuple(kernel_size), interpolation, coordinate_mapping, align_corners,
                                           "poly6" if window_function else "none", normalize)
                self.searches = 0

            def forward(self, inp_features, inp_positions, out_positions, extents, user_neighbors_index=None,
                        user_neighbors_row_splits=None, user_neighbors_importance=None):
                if user_neighbors_index is None:
                    self.searches += 1
                    nb = radius_search(inp_positions, out_positions, extents / 2, ignore_query_point=True)
                else:
                    nb = radius_search(inp_positions, out_positions, extents / 2, ignore_query_point=True)
                    assert torch.equal(nb.index, user_neighbors_index.long())
                geometry = cconv_geometry(inp_positions, out_positions, extents, nb, self.options)
                return cconv_apply(self.kernel, inp_features, geometry) + self.bias

        class FixedRadiusSearch:
            def __init__(self, return_distances, ignore_query_point):
                self.ignore = ignore_query_point

            def __call__(self, points, queries, radius):
                return radius_search(points, queries, radius, ignore_query_point=self.ignore)


def test_the_open3d_variant_is_our_network_on_other_layers():
    torch.manual_seed(0)
    net = CConvNet().eval()
    pos, vel, box, normals = ops.bench_scene(80)
    o3d = ops.Open3DNetwork(FakeML3D, net).eval()
    with torch.no_grad():
        torch.testing.assert_close(o3d(pos, vel, box, normals), net(pos, vel, box, normals))
        assert [getattr(o3d, n).layer.searches for n in ops.LAYERS] == [1] * 5  # each layer searched once
        feats, inp, geometry = ops.layer_inputs(net, pos, vel, box, normals)["conv1"]
        torch.testing.assert_close(o3d.conv1(feats, inp, pos, neighbors=geometry.neighbors),
                                   net.conv1(feats, inp, pos, geometry=geometry))
    clip = train.bench_clip(80, 1 / 50)
    train.iteration(o3d, clip, position_gradients=False)()  # the loss's step runs on the Open3D variant
