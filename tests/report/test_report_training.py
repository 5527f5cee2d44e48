"""The training-recipe study's table and plot (docs/training.md) from runs' curve.csv, checkpoint config and
eval metrics; a run that was never evaluated is named."""
import json

import pytest
import torch
from omegaconf import OmegaConf

from pipeline.errors import UserInputError
from pipeline.report import training
from pipeline.train.progress import COLUMNS, Curve


def fake_run(root, run, batch, points, n1):
    folder = root / "checkpoints" / "ds-v1" / run
    curve = Curve(folder / "curve.csv", 0)
    for it, valid in points:
        curve.add({**dict.fromkeys(COLUMNS, 1.0), "iteration": it, "samples": it * batch, "core_hours": it / 100,
                   "valid_n1_mm": valid, "load1": 2.0})
    config = OmegaConf.to_yaml({"train": {"batch_size": batch, "lr": 1e-3, "lr_schedule": "reference"}})
    torch.save({"format": "lfcc.checkpoint", "version": 1, "model": {}, "optimizer": {}, "scheduler": {},
                "iteration": points[-1][0], "epoch": 0, "taken": 0, "config": config}, folder / "last.pt")
    evaluated(root, run, n1)


def evaluated(root, label, n1):
    out = root / "eval" / "ds-v1" / label / "test"
    out.mkdir(parents=True)
    summary = {"n1_mm": n1, "n2_mm": 3 * n1, "baseline_n1_mm": 3.0, "baseline_n2_mm": 9.0}
    (out / "metrics.json").write_text(json.dumps({"summary": summary}))


def test_the_study_tables_each_recipe_beside_the_references(tmp_path):
    fake_run(tmp_path, "b1", 1, [(10, 2.5), (20, 2.0)], 1.9)
    fake_run(tmp_path, "b4", 4, [(5, 2.8), (10, 2.4)], 2.3)
    evaluated(tmp_path, "published", 2.1)
    training.main([str(tmp_path), "ds-v1", str(tmp_path / "out"), "b1", "b4", "--reference", "published"])
    table = (tmp_path / "out" / "study.md").read_text().splitlines()
    assert table[2].startswith("| b1 | 1 | 0.001 | reference | 20 | 20 | 0.20 | 2.0-2.0 | 2.00 | 1.90 | 5.70 |")
    assert table[3].startswith("| b4 | 4 |") and "| 2.30 | 6.90 | 3.00 / 9.00 |" in table[3]
    assert table[4].startswith("| published |") and "| 2.10 | 6.30 |" in table[4]
    assert (tmp_path / "out" / "study.png").stat().st_size > 1000


def test_a_run_never_evaluated_is_named(tmp_path):
    fake_run(tmp_path, "b1", 1, [(10, 2.5)], 1.9)
    with pytest.raises(UserInputError, match="eval/ds-v1/missing/test/metrics.json: not evaluated"):
        training.rows(tmp_path, "ds-v1", ["b1"], ["missing"])
