"""Viscosity set at test time (the paper's Fig. 6): `rollout.viscosity`, one value or one per fluid body."""
from __future__ import annotations

import pytest
import torch

from conftest import run_lfcc
from pipeline.errors import UserInputError
from pipeline.config import ModelConfig
from pipeline.model.cconv_net import CConvNet
from pipeline.rollout.simulate import Rollout
from test_rollout import SMALL, cube, scene


class SeenViscosity(torch.nn.Module):
    """A zero-correction viscosity network that records the viscosity input of every step."""

    def __init__(self, use_viscosity=True):
        super().__init__()
        self.net = CConvNet(ModelConfig(channels=list(SMALL.channels), use_viscosity=use_viscosity))
        self.config, self.seen = self.net.config, []

    def geometry(self, pos, box):
        return self.net.geometry(pos, box)

    def forward(self, pos, vel, box, box_normals, viscosity=None, geometry=None):
        self.seen.append(None if viscosity is None else torch.as_tensor(viscosity).expand(len(pos), 1).clone())
        return torch.zeros_like(pos)


def two_bodies():
    spec = scene([cube(x=-0.3), cube(x=0.3, scale=0.15)])
    spec.effects = {"viscosity": {"method": "weiler_2018", "coefficient": 0.1}}
    return spec, [len(p) for p in spec.body_particles()]


@pytest.mark.parametrize("setting, expected", [(None, lambda n: [0.1] * sum(n)),
                                               ([0.27], lambda n: [0.27] * sum(n)),
                                               ([0.04, 0.27], lambda n: [0.04] * n[0] + [0.27] * n[1])])
def test_each_particle_gets_its_bodys_viscosity(setting, expected):
    spec, counts = two_bodies()
    net = SeenViscosity()
    list(Rollout(net, spec, "cpu", viscosity=setting).frames(2))
    assert len(net.seen) == 2
    for nu in net.seen:
        assert nu[:, 0].tolist() == pytest.approx(expected(counts))


def test_a_wrong_count_or_a_model_without_viscosity_is_refused():
    spec, _ = two_bodies()
    with pytest.raises(UserInputError, match="one per body"):
        Rollout(SeenViscosity(), spec, "cpu", viscosity=[0.1, 0.2, 0.3])
    with pytest.raises(UserInputError, match="trained with viscosity"):
        Rollout(SeenViscosity(use_viscosity=False), spec, "cpu", viscosity=[0.1])


def test_removed_particles_take_their_viscosity_with_them():
    """A body below the removal floor leaves; the other body's particles keep their own value."""
    spec = scene([cube(x=-0.3), cube(x=0.3, scale=0.15)], allow_outside=True)
    spec.bodies[0].position[1] = -5.0  # far below the container: removed after the first step
    net = SeenViscosity()
    frames = list(Rollout(net, spec, "cpu", viscosity=[0.04, 0.27]).frames(2))
    assert len(frames[1].removed) > 0 and len(frames[1].ids) == len(net.seen[1])
    assert net.seen[1][:, 0].tolist() == pytest.approx([0.27] * len(frames[1].ids))


def test_a_bad_viscosity_setting_is_refused_by_the_command(out_root):
    r = run_lfcc("rollout", "rollout.scene=drop_box", "rollout.viscosity=[-0.1]")
    assert r.returncode == 2 and "rollout.viscosity" in r.stderr, r.stderr
