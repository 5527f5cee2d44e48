"""Learned sub-stepping (`rollout.substep_fraction`): a fast frame runs k learned steps of dt / k, a slow one
runs one; off by default; only for a network that takes its time step as an input."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from conftest import run_lfcc
from pipeline.config import ModelConfig
from pipeline.errors import UserInputError
from pipeline.model.integrate import step
from pipeline.scenes.world import GRAVITY
from pipeline.rollout.simulate import Rollout, Substeps
from test_rollout import SMALL, cube, scene, zero_net

TIMED = ModelConfig(channels=list(SMALL.channels), time_step_input=True)
REACH = 0.5 * TIMED.extent  # the filter radius the fraction is of


class SeenSteps(torch.nn.Module):
    """The zero-correction network with a time-step input, recording the dt of every step it takes."""

    def __init__(self):
        super().__init__()
        self.net = zero_net(TIMED)
        self.config, self.seen = self.net.config, []

    def geometry(self, pos, box):
        return self.net.geometry(pos, box)

    def forward(self, pos, vel, box, box_normals, viscosity=None, geometry=None, dt=None):
        self.seen.append(dt)
        return self.net(pos, vel, box, box_normals, viscosity, geometry=geometry, dt=dt)


@pytest.mark.parametrize("speed, most, expected", [(0.0, 4, 1), (10.0, 4, 4), (10.0, 2, 2), (2.0, 8, 1),
                                                   (3.0, 8, 2)])
def test_the_count_is_the_fewest_steps_that_keep_the_fastest_particle_under_the_fraction(speed, most, expected):
    vel = torch.tensor([[speed, 0.0, 0.0], [0.0, 0.0, 0.0]])
    k = Substeps(0.5, most).count(vel, 0.02, REACH)
    travel = (speed + 9.81 * 0.02) * 0.02  # its speed after a frame of gravity, for a frame
    assert k == expected == max(1, min(most, math.ceil(travel / (0.5 * REACH))))


def test_a_fast_frame_is_split_into_k_learned_steps_of_dt_over_k():
    spec = scene([cube(y=1.0, v=(6.0, 0.0, 0.0))], duration=0.1)
    net = SeenSteps()
    sim = Rollout(net, spec, "cpu", substeps=Substeps(0.5, 4))
    split = list(sim.frames(2))
    assert [f.substeps for f in split[1:]] == [3, 3]  # 6.2 m/s for 20 ms: 0.124 m, 2.2 halves of the radius
    assert net.seen == pytest.approx([0.02 / 3] * 6)
    pos, vel = (torch.from_numpy(a.astype(np.float32)) for a in spec.initial_state())
    for _ in range(3):  # frame 1 by hand: three steps of a third of the frame
        pos, vel, _ = step(zero_net(TIMED), pos, vel, sim.box, sim.box_normals, None, 0.02 / 3, GRAVITY)
    assert torch.equal(torch.from_numpy(split[1].pos), pos)
    plain = list(Rollout(zero_net(TIMED), spec, "cpu").frames(2))
    assert [f.substeps for f in plain[1:]] == [1, 1] and not np.allclose(plain[1].pos, split[1].pos)


def test_a_slow_frame_is_one_step():
    net = SeenSteps()
    frames = list(Rollout(net, scene([cube()]), "cpu", substeps=Substeps(0.5, 4)).frames(2))
    assert [f.substeps for f in frames[1:]] == [1, 1] and net.seen == pytest.approx([0.02, 0.02])


def test_sub_stepping_a_network_without_the_time_step_input_is_refused():
    with pytest.raises(UserInputError, match="model.time_step_input=true"):
        Rollout(zero_net(), scene([cube()]), "cpu", substeps=Substeps(0.5))


@pytest.mark.parametrize("setting", ["rollout.substep_fraction=0", "rollout.substep_fraction=nan",
                                     "rollout.max_substeps=0"])
def test_a_bad_sub_step_setting_is_refused_by_the_command(out_root, setting):
    r = run_lfcc("rollout", "rollout.scene=drop_box", setting)
    assert r.returncode == 2 and setting.split("=")[0] in r.stderr, r.stderr
