"""viewer.html: self-contained (nothing fetched, the vendored three.js the file its lock names), its frames."""
from __future__ import annotations

import base64
import hashlib
import json
import re
import shutil

import numpy as np
import pytest

from conftest import run_lfcc
from pipeline.rollout import viewer
from pipeline.rollout.render import view_bounds
from pipeline.rollout.run import load_scene
from pipeline.rollout.simulate import Frame
from pipeline.rollout.viewer import Side, page


@pytest.fixture(scope="module")
def obstacle_scene():
    spec = load_scene("emitter_obstacle")
    return spec, spec.domain().meshes(), view_bounds(spec)


def frames(count: int, particles: int, seed: int = 0) -> list[Frame]:
    rng = np.random.default_rng(seed)
    out = []
    for k in range(count):
        n = particles + k  # one more each frame, as under an emitter
        pos = rng.uniform([-0.5, 0.0, -0.5], [0.5, 1.0, 0.5], (n, 3)).astype(np.float32)
        out.append(Frame(k, k / 50, pos, rng.normal(size=(n, 3)).astype(np.float32), np.arange(n), 0,
                         np.zeros(0, np.int64), 0.0))
    return out


def parts(html: str) -> tuple[dict, bytes, str]:
    """The embedded data, the inlined library and the page without the library."""
    data = re.search(r'<script type="application/json" id="data">(.*?)</script>', html, re.S).group(1)
    lib = re.search(r'<script type="text/plain" id="three">(.*?)</script>', html, re.S)
    return json.loads(data), base64.b64decode(lib.group(1)), html[:lib.start(1)] + html[lib.end(1):]


def test_the_viewer_is_one_file_that_fetches_nothing_with_the_locked_library(obstacle_scene):
    spec, meshes, bounds = obstacle_scene
    html = page("m on s", meshes, bounds, spec.particle_radius, 50.0, [Side("learned", frames(3, 10))])
    data, lib, rest = parts(html)
    lock = json.loads(viewer.LOCK.read_text())
    assert hashlib.sha256(lib).hexdigest() == lock["sha256"] == hashlib.sha256(
        (viewer.WEB / lock["file"]).read_bytes()).hexdigest()
    assert (viewer.WEB / lock["license_file"]).read_text().startswith("The MIT License")
    # no URL outside the library's own text (its namespace strings are never fetched), no external element
    assert not re.search(r"https?:", rest) and not re.search(r"<(script|img|iframe)[^>]*\ssrc=|<link", rest)
    assert not re.search(r"\b(fetch|XMLHttpRequest|importScripts)\s*\(", rest)
    assert data["frames"] == [0, 1, 2] and data["sides"][0]["counts"] == [10, 11, 12]
    assert len(np.frombuffer(base64.b64decode(data["obstacle_points"]), np.float32)) > 0  # the block is drawn


def test_positions_come_back_to_a_fraction_of_a_millimetre_and_sides_share_the_frames(obstacle_scene):
    spec, meshes, bounds = obstacle_scene
    learned, truth = frames(4, 5), frames(2, 7, seed=1)  # the ground truth ended earlier
    data, _, _ = parts(page("t", meshes, bounds, spec.particle_radius, 50.0,
                            [Side("learned", learned), Side("DFSPH", truth)]))
    assert data["frames"] == [0, 1, 2, 3] and [s["counts"] for s in data["sides"]] == [[5, 6, 7, 8], [7, 8, 0, 0]]
    q = np.frombuffer(base64.b64decode(data["sides"][0]["positions"]), "<u2").reshape(-1, 3)
    low, high = np.array(data["low"]), np.array(data["high"])
    back = low + q / 65535 * (high - low)
    assert np.abs(back - np.concatenate([f.pos for f in learned])).max() < 1e-4


def test_a_large_rollout_is_embedded_every_kth_frame_within_the_bound(obstacle_scene, monkeypatch):
    spec, meshes, bounds = obstacle_scene
    monkeypatch.setattr(viewer, "MAX_EMBED_BYTES", 7 * 100 * 10)  # room for about 10 frames of 100
    data, _, _ = parts(page("t", meshes, bounds, spec.particle_radius, 50.0, [Side("learned", frames(30, 100))]))
    assert data["every"] == 4 and data["frames"] == list(range(0, 30, 4)) and data["fps"] == 12.5


def test_a_changed_vendored_library_is_refused(tmp_path, monkeypatch):
    web = tmp_path / "web"
    shutil.copytree(viewer.WEB, web)
    (web / "three.module.min.js").write_bytes(b"export const hacked = 1;")
    monkeypatch.setattr(viewer, "WEB", web)
    monkeypatch.setattr(viewer, "LOCK", web / "three.lock.json")
    with pytest.raises(RuntimeError, match="sha256"):
        viewer.three_source()


def test_rollout_viewer_must_be_a_bool(tmp_path):
    r = run_lfcc("rollout", "rollout.viewer=sometimes", root=tmp_path / "out")
    assert r.returncode == 2 and "rollout.viewer" in r.stderr
