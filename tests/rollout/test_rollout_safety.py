"""`lfcc rollout` and the stability suite: checks before the model or any rollout, empty frames exported, a
killed or shorter rerun never leaving old frames beside a new summary, one run per folder."""
import json
import os
from pathlib import Path

import numpy as np
import pytest
import torch

from conftest import composed
from pipeline.errors import ConfigError, SpecError, UserInputError
from pipeline.model import checkpoint
from pipeline.model.cconv_net import CConvNet
from pipeline.model.dlf_weights import to_dlf


def test_an_empty_frame_exports_to_vtk_beside_full_ones(tmp_path):
    from xml.etree import ElementTree as ET

    from pipeline.rollout.export import Exporter
    from pipeline.rollout.simulate import Frame

    def frame(k: int, n: int) -> Frame:  # an emitter that has not started yet, then one particle
        return Frame(k, k / 50, np.ones((n, 3), np.float32), np.zeros((n, 3), np.float32), np.arange(n), n,
                     np.zeros(0, np.int64), 0.0)

    exporter = Exporter(tmp_path, ["vtk"])
    for k, n in enumerate([0, 0, 1]):
        exporter.add(frame(k, n))
    exporter.close()
    piece = ET.parse(tmp_path / "vtk" / "frame_00000.vtu").getroot().find("UnstructuredGrid/Piece")
    assert piece.get("NumberOfPoints") == "0"
    assert [a.get("Name") for a in piece.find("PointData")] == ["velocity", "speed", "id"]
    listed = [d.get("file") for d in ET.parse(tmp_path / "rollout.pvd").getroot().find("Collection")]
    assert listed == [f"vtk/frame_0000{k}.vtu" for k in range(3)]


def test_every_suite_scene_and_the_device_are_checked_before_the_model_or_any_rollout(monkeypatch):
    from pipeline.rollout import stage

    monkeypatch.setattr(stage, "load_model", lambda *a: pytest.fail("the model was loaded"))
    monkeypatch.setattr(stage.stability, "run_suite", lambda *a: pytest.fail("the suite ran"))
    suite = ["+suite=smoke", "rollout.suite.scenes=[particle_pair,no_such_scene]", "rollout.suite.at_rest=[]",
             "rollout.suite.twins=[]"]
    with pytest.raises(UserInputError, match="rollout.scene=no_such_scene: neither a file nor a preset"):
        stage.run(composed("rollout", *suite))
    with pytest.raises(ConfigError, match="rollout.device='cuda:7'"):
        stage.run(composed("rollout", *suite, "rollout.device=cuda:7"))


def test_a_suite_scene_over_the_particle_limit_is_refused_before_the_first_rolls_out(monkeypatch):
    from pipeline.rollout import stability

    cfg = composed("rollout", "+suite=smoke", "rollout.suite.scenes=[particle_pair,emitter_obstacle]",
                   "rollout.suite.at_rest=[]", "rollout.suite.twins=[]", "scene.max_particles=1000")
    with pytest.raises(SpecError, match="emitter_obstacle: emitter 0 .* limit of 1000 .scene.max_particles"):
        stability.suite_specs(cfg)


def rollout_args(weights: Path, frames: int) -> list[str]:
    return ["rollout", f"rollout.checkpoint=dlf:{weights}", "rollout.scene=drop_box", f"rollout.frames={frames}",
            "rollout.export=[ply]", "rollout.boundary_guard=true", "tracking=off"]


@pytest.mark.slow
def test_a_killed_or_shorter_rerun_never_leaves_old_frames_beside_a_new_summary_and_one_run_at_a_time(tmp_path):
    import signal
    import subprocess
    import time

    from conftest import LFCC, run_lfcc

    weights = tmp_path / "zero.pt"  # the network adds nothing: gravity, the guard keeps the fluid in the box
    torch.save(to_dlf({k: torch.zeros_like(v) for k, v in CConvNet().state_dict().items()}), weights)
    root = tmp_path / "out"
    out = root / "rollouts" / checkpoint.PUBLISHED_LABEL / "drop_box"

    def steps_and_frames() -> tuple[int, int]:
        return (json.loads((out / "summary.json").read_text())["meta"]["steps"],
                len(list((out / "ply").glob("*.ply"))))

    r = run_lfcc(*rollout_args(weights, 10), root=root)
    assert r.returncode == 0, r.stderr[-3000:]
    assert steps_and_frames() == (10, 11)
    env = {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"} | {"LFCC_ROOT": str(root)}
    long_run = subprocess.Popen([LFCC, *rollout_args(weights, 5000)], env=env, stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL)
    try:
        started = time.monotonic()
        while len(list(out.with_name(".drop_box.new").glob("ply/*.ply"))) < 5:
            assert long_run.poll() is None and time.monotonic() - started < 300, "the long run did not get going"
            time.sleep(0.5)
        second = run_lfcc(*rollout_args(weights, 3), root=root)
        assert second.returncode == 4 and f"in use by pid {long_run.pid}" in second.stderr, second.stderr[-3000:]
        assert f"rollout folder {out} is in use" in second.stderr and len(second.stderr.strip().splitlines()) == 1
    finally:
        long_run.send_signal(signal.SIGTERM)
        long_run.wait()
    assert steps_and_frames() == (10, 11)  # the killed run's frames stayed out of the finished run's folder
    r = run_lfcc(*rollout_args(weights, 3), root=root)
    assert r.returncode == 0, r.stderr[-3000:]
    assert steps_and_frames() == (3, 4)  # a shorter rerun: its own frames only
    assert sorted(p.name for p in out.parent.iterdir()) == [".drop_box.lock", "drop_box"]


class _Model:
    """What run_suite reads of a loaded model (pipeline.model.checkpoint)."""
    label, title, run_id, net = "m", "m", None, torch.nn.Linear(1, 1)


def _suite_run(tmp_path, monkeypatch, run_case):
    from pipeline.rollout import stability

    cfg = composed("rollout", "+suite=smoke", f"paths.root={tmp_path}", "tracking=off",
                   "rollout.suite.scenes=[particle_pair]", "rollout.suite.simulators=[learned]")
    monkeypatch.setattr(stability, "run_case", run_case)
    return stability.run_suite(cfg, _Model(), "m.pt", torch.device("cpu"), stability.suite_specs(cfg))


def test_the_suite_refuses_a_folder_another_run_writes(tmp_path, monkeypatch, holder):
    from pipeline.errors import InUseError

    proc = holder(tmp_path / "rollouts" / "m", ".smoke.lock")
    with pytest.raises(InUseError, match=rf"suite folder .*smoke is in use by pid {proc.pid}"):
        _suite_run(tmp_path, monkeypatch, lambda *a: pytest.fail("a case ran"))


def test_a_killed_suite_rerun_keeps_the_last_suites_files(tmp_path, monkeypatch):
    last = tmp_path / "rollouts" / "m" / "smoke"
    last.mkdir(parents=True)
    (last / "stability.md").write_text("last run")

    def killed(cfg, tm, net, device, ref, name, spec, simulator, thresholds, new):
        (new / "png").mkdir()
        (new / "png" / f"{name}.png").write_text("this run")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        _suite_run(tmp_path, monkeypatch, killed)
    assert sorted(p.name for p in last.iterdir()) == ["stability.md"]
    assert (last / "stability.md").read_text() == "last run"
    assert sorted(p.name for p in last.parent.iterdir()) == [".smoke.lock", "smoke"]  # no .smoke.new
