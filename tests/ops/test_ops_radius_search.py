"""radius_search against brute force, including the awkward cases."""
import pytest
import torch

import reference
from conftest import under_scalar_kernels
from pipeline.ops import radius_search, torch_impl


def as_lists(nb):
    rs = nb.row_splits.tolist()
    return [sorted(nb.index[rs[q]:rs[q + 1]].tolist()) for q in range(len(rs) - 1)]


def check_against_brute_force(points, queries, radius, ignore):
    nb = radius_search(points, queries, radius, ignore)
    assert nb.row_splits.dtype == torch.int64 and nb.index.dtype == torch.int64
    assert as_lists(nb) == reference.radius_search(points, queries, radius, ignore)
    d2 = ((points[nb.index] - torch.repeat_interleave(queries, nb.counts, dim=0)) ** 2).sum(1)
    torch.testing.assert_close(nb.sqdist, d2.to(nb.sqdist.dtype))
    return nb


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("ignore", [False, True])
def test_random_points_match_brute_force(dtype, ignore):
    g = torch.Generator().manual_seed(1)
    points = torch.rand(300, 3, generator=g, dtype=dtype)
    queries = torch.cat([points[:50], torch.rand(50, 3, generator=g, dtype=dtype)])
    check_against_brute_force(points, queries, 0.15, ignore)


def test_duplicates_isolated_and_far_points():
    pts = torch.tensor([[0.0, 0, 0], [0.0, 0, 0], [0.05, 0, 0], [5.0, 5, 5], [1e6, -1e6, 3e5], [0.1, 0, 0]],
                       dtype=torch.float64)
    queries = torch.tensor([[0.0, 0, 0], [5.0, 5, 5], [1e6, -1e6, 3e5], [-3.0, 0, 0]], dtype=torch.float64)
    nb = check_against_brute_force(pts, queries, 0.1, ignore=False)
    assert as_lists(nb)[0] == [0, 1, 2, 5]  # inclusive at exactly the radius
    nb = check_against_brute_force(pts, queries, 0.1, ignore=True)
    assert as_lists(nb) == [[2, 5], [], [], []]  # both duplicates of the query are excluded


def test_zero_points_and_zero_queries():
    empty = torch.zeros(0, 3)
    some = torch.rand(5, 3)
    nb = radius_search(empty, some, 0.1)
    assert nb.row_splits.tolist() == [0] * 6 and nb.index.numel() == 0
    nb = radius_search(some, empty, 0.1)
    assert nb.row_splits.tolist() == [0] and nb.index.numel() == 0


def test_result_does_not_depend_on_thread_count():
    pts = torch.rand(2000, 3)
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        one = radius_search(pts, pts, 0.08, True)
        torch.set_num_threads(2)
        two = radius_search(pts, pts, 0.08, True)
    finally:
        torch.set_num_threads(threads)
    for a, b in zip(one, two):
        assert torch.equal(a, b)


def test_torch_backend_matches_compiled():
    pts = torch.rand(400, 3, dtype=torch.float64)
    a = radius_search(pts, pts[:100], 0.12, True)
    b = radius_search(pts, pts[:100], 0.12, True, backend="torch")
    assert as_lists(a) == as_lists(b)


def pairs_and_sqdist(nb):
    """(query, point) pairs in a fixed order, and their squared distances."""
    row = nb.rows
    order = torch.argsort(row * (int(nb.index.max()) + 1) + nb.index)
    return torch.stack([row, nb.index], 1)[order], nb.sqdist[order]


def test_float32_lattice_at_its_spacing_is_inclusive():
    """Open3D's test |d|^2 <= float32(r) * float32(r), not float32(r * r), one ulp smaller for r = 0.1."""
    axis = torch.arange(6, dtype=torch.float32) * 0.1
    pts = torch.stack(torch.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3)
    r = torch.tensor(0.1, dtype=torch.float32)
    diff = pts[None] - pts[:, None]
    d2 = (diff * diff).sum(-1)  # pairs near r differ along one axis: exact in any summation order
    inclusive = int((d2 <= r * r).sum()) - len(pts)  # minus the query points themselves
    assert inclusive > int((d2 <= torch.tensor(0.1 * 0.1, dtype=torch.float32)).sum()) - len(pts)
    assert check_against_brute_force(pts, pts, 0.1, True).index.numel() == inclusive
    assert radius_search(pts, pts, 0.1, True, backend="torch").index.numel() == inclusive


def test_pair_at_float32_radius_across_two_cell_boundaries_is_found():
    """The lowest point is the grid's origin; cells of edge 0.1 (not float32(0.1)) would put the query
    and the far point, |dx| = float32(0.1), two cells apart (coordinates from a search for such a pair)."""
    pts = torch.tensor([[-0.08999999612569809, 0, 0], [0.11000000685453415, 0, 0]], dtype=torch.float32)
    query = torch.tensor([[0.010000002570450306, 0, 0]], dtype=torch.float32)
    assert float(pts[1, 0] - query[0, 0]) == float(torch.tensor(0.1, dtype=torch.float32))
    assert as_lists(check_against_brute_force(pts, query, 0.1, False)) == [[0, 1]]


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_compiled_and_torch_agree_within_an_ulp_of_the_radius(dtype):
    """Points on the sphere of radius r around each query, and one ulp inside and outside."""
    radius = 0.07  # representable in neither dtype
    g = torch.Generator().manual_seed(11)
    queries = torch.rand(150, 3, generator=g, dtype=dtype)
    dirs = torch.nn.functional.normalize(torch.randn(150, 3, generator=g, dtype=dtype), dim=1)
    on_sphere = queries + torch.tensor(radius, dtype=dtype) * dirs
    away = 2 * on_sphere - queries
    points = torch.cat([on_sphere, torch.nextafter(on_sphere, queries), torch.nextafter(on_sphere, away)])
    compiled = check_against_brute_force(points, queries, radius, False)
    pairs, sqdist = pairs_and_sqdist(compiled)
    torch_pairs, torch_sqdist = pairs_and_sqdist(radius_search(points, queries, radius, backend="torch"))
    assert torch.equal(pairs, torch_pairs) and torch.equal(sqdist, torch_sqdist)
    # the designed pairs straddle r^2: some in, some out, all within a few coordinate ulps of it
    r = torch.tensor(radius, dtype=dtype)
    designed = torch_impl.squared_norm(points - queries.repeat(3, 1))
    inside = designed <= r * r
    assert inside.any() and (~inside).any()
    assert bool(((designed - r * r).abs() <= 8 * torch.finfo(dtype).eps * r).all())


@pytest.mark.parametrize("bad, message", [
    (dict(points=torch.zeros(4, 2)), "shape \\[N, 3\\]"),
    (dict(points=torch.zeros(4, 3, dtype=torch.int64)), "float32 or float64"),
    (dict(points=torch.tensor([[0.0, float("nan"), 0.0]])), "non-finite"),
    (dict(radius=-0.1), "positive finite"),
    (dict(radius=float("inf")), "positive finite"),
    (dict(queries=torch.zeros(3, 3, dtype=torch.float64)), "one dtype"),
    (dict(queries=torch.zeros(3, 3, device="meta")), "one device"),
])
def test_bad_input_is_rejected_clearly(bad, message):
    args = dict(points=torch.zeros(4, 3), queries=torch.zeros(3, 3), radius=0.1)
    args.update(bad)
    with pytest.raises((ValueError, TypeError), match=message):
        radius_search(**args)


def searches_of_awkward_scenes() -> dict:
    """float32 searches whose candidate runs have every length mod 8, with duplicates of the queries
    (the self test), lattice pairs at exactly the radius and a far cluster."""
    g = torch.Generator().manual_seed(3)
    blob = torch.rand(700, 3, generator=g)
    axis = torch.arange(7, dtype=torch.float32) * 0.1
    lattice = torch.stack(torch.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3)
    scenes = {"blob": (blob, torch.cat([blob[:50], torch.rand(40, 3, generator=g)]), 0.13),
              "lattice": (lattice, lattice, 0.1),
              "clustered": (torch.cat([blob * 0.05, blob[:9] + 3.0]), blob[:30] * 0.05, 0.02)}
    return {(name, ignore): tuple(radius_search(p, q, r, ignore)) for name, (p, q, r) in scenes.items()
            for ignore in (False, True)}


def test_float32_vector_scan_gives_the_scalar_scans_pairs_order_and_bits(tmp_path):
    """float32 candidates run 8 per AVX2 vector (csrc/radius_search/radius_search_cpu.cpp): the same rows,
    in the same order, with the same squared distances as the scalar scan (ATEN_CPU_CAPABILITY=default)."""
    ours = searches_of_awkward_scenes()
    scalar = under_scalar_kernels(__file__, "searches_of_awkward_scenes", tmp_path / "scalar.pt")
    assert scalar.keys() == ours.keys()
    for key, result in ours.items():
        assert result[0].numel() > 1 and result[1].numel() > 0, key
        for a, b in zip(result, scalar[key]):
            assert torch.equal(a, b), key
