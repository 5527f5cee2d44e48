"""Rollout pictures (the numpy splat renderer) and the writer that makes them beside the simulation."""
from __future__ import annotations

import threading

import numpy as np
import pytest

from pipeline.rollout.render import MIN_SPEED_SCALE, OBSTACLE_EDGE, Renderer, speed_scale, view_bounds
from pipeline.rollout.run import load_scene
from pipeline.rollout.writer import Writer


@pytest.fixture(scope="module")
def obstacle_scene():
    """emitter_obstacle: a box with a block at x, z in [-0.3, 0.3], y in [0.35, 0.65]."""
    spec = load_scene("emitter_obstacle")
    return Renderer(spec.domain().meshes(), view_bounds(spec), spec.particle_radius, "test")


def pixel(renderer: Renderer, view: int, img: np.ndarray, point) -> np.ndarray:
    panel = renderer.panels[view]
    row, col, _ = panel.project(np.array([point], np.float64))
    return img[panel.origin[0] + int(np.rint(row[0])), panel.origin[1] + int(np.rint(col[0]))]


def test_a_particle_is_drawn_where_it_is_in_its_speeds_colour(obstacle_scene):
    r = obstacle_scene
    fast, slow = (0.6, 0.5, 0.8), (-0.6, 1.2, 0.0)
    img = r.image(np.array([fast, slow]), np.array([[0.0, -3.0, 0.0], [0.0, 0.0, 0.0]]), "frame 0", 2.0)
    for view in (0, 1):
        assert (pixel(r, view, img, fast) == r.lut[255]).all()  # faster than the scale: its top colour
        assert (pixel(r, view, img, slow) == r.lut[0]).all()
    empty = r.image(np.zeros((0, 3)), np.zeros((0, 3)), "frame 0", 2.0)
    assert (pixel(r, 0, empty, fast) == 255).all() and (pixel(r, 0, empty, slow) == 255).all()


def test_the_obstacle_hides_the_fluid_behind_it_and_shows_in_both_views(obstacle_scene):
    r = obstacle_scene
    behind, in_front = (0.0, 0.5, -0.8), (0.1, 0.5, 0.8)  # seen from +z (the side view), behind / before the block
    vel = np.array([[0.0, 2.0, 0.0]])
    img = r.image(np.array([behind]), vel, "", 2.0)
    assert not (pixel(r, 0, img, behind) == r.lut[255]).all()  # the block's samples are nearer the eye
    assert (pixel(r, 1, img, behind) == r.lut[255]).all()  # from above it is beside the block
    assert (pixel(r, 0, r.image(np.array([in_front]), vel, "", 2.0), in_front) == r.lut[255]).all()
    obstacle_edge = (img == OBSTACLE_EDGE).all(2)
    for panel in r.panels:
        rows, cols = np.nonzero(obstacle_edge[panel.origin[0]:panel.origin[0] + panel.shape[0],
                                              panel.origin[1]:panel.origin[1] + panel.shape[1]])
        assert len(rows) and np.isclose(np.ptp(cols) / panel.scale, 0.6, atol=0.02)  # the block's 0.6 m width


def test_the_colour_scale_is_set_from_the_speeds_not_their_outliers():
    v = np.zeros((1000, 3))
    v[:, 0] = np.linspace(0.0, 2.0, 1000)
    v[:5, 1] = 50.0  # five particles flung away
    assert speed_scale([v]) == pytest.approx(np.percentile(np.linalg.norm(v, axis=1), 99))
    assert speed_scale([v]) < 2.1
    assert speed_scale([np.zeros((10, 3))]) == MIN_SPEED_SCALE and speed_scale([]) == MIN_SPEED_SCALE


def test_the_writer_runs_jobs_in_order_beside_the_caller():
    done, caller = [], threading.get_ident()
    with Writer(depth=2) as w:
        for k in range(10):  # more than the queue holds: submit waits, nothing is lost
            w.submit(lambda k: done.append((k, threading.get_ident())), k)
        w.close()
    assert [k for k, _ in done] == list(range(10)) and all(t != caller for _, t in done)


def test_a_failing_write_is_raised_to_the_caller_and_the_later_jobs_dropped():
    done = []

    def fail():
        raise OSError("disk full")

    w = Writer()
    w.submit(done.append, 1)
    w.submit(fail)
    w.submit(done.append, 2)
    with pytest.raises(OSError, match="disk full"):
        w.close()
    assert done == [1]


def test_a_failing_simulation_drops_what_waits_to_be_written():
    gate, done = threading.Event(), []
    with pytest.raises(KeyError):
        with Writer() as w:
            w.submit(gate.wait)  # the writer is busy when the simulation fails
            w.submit(done.append, 1)
            threading.Timer(0.2, gate.set).start()
            raise KeyError("the simulation failed")
    assert done == []
