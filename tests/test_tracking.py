"""A stage run is an MLflow run in the sqlite store under the output root, readable back; an unreachable or
corrupted tracking store fails fast with one line."""
import os
import subprocess
import sys
import time

import pytest

from hydra import compose, initialize_config_dir
from mlflow.tracking import MlflowClient

from pipeline import config, tracking
from conftest import run_lfcc
from pipeline.paths import CONF_DIR, Paths


def test_stage_run_logs_params_metric_series_and_artifact(out_root, tmp_path):
    config.register()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose(config_name="data", overrides=["tracking.metric_batch=3"])
    artifact = tmp_path / "result.json"
    artifact.write_text('{"ok": true}')
    with tracking.stage_run(cfg, "scenes") as run:
        for step in range(7):
            run.log_metric("loss", 1.0 / (step + 1), step)
        run.log_artifact(artifact)
        with tracking.stage_run(cfg, "child") as child:
            child.log_metric("x", 2.0)
    paths = Paths.from_config(cfg.paths)
    assert (paths.root / "mlflow.db").exists()
    assert "MLFLOW_TRACKING_URI" not in os.environ  # later runs in this process or its children are not redirected
    client = MlflowClient(tracking_uri=f"sqlite:///{paths.root / 'mlflow.db'}")
    got = client.get_run(run.run_id)
    assert got.data.params["dataset.name"] == "default"
    assert got.data.tags["lfcc.stage"] == "scenes" and "version.torch" in got.data.tags
    history = client.get_metric_history(run.run_id, "loss")
    assert [m.step for m in sorted(history, key=lambda m: m.step)] == list(range(7))
    names = {a.path for a in client.list_artifacts(run.run_id)}
    assert {"result.json", "config.yaml"} <= names
    assert client.get_run(child.run_id).data.tags["mlflow.parentRunId"] == run.run_id


@pytest.mark.slow
@pytest.mark.parametrize("uri", ["http://127.0.0.1:9", "http://no-such-host.invalid:5000"])
def test_an_unreachable_tracking_server_fails_fast(tiny_data, tmp_path, uri):
    root, store = tiny_data
    t0 = time.monotonic()
    r = run_lfcc("data", "verify", f"dataset.store={store.path}", f"tracking.uri={uri}", root=tmp_path, timeout=120)
    assert time.monotonic() - t0 < 60
    assert r.returncode == 2 and uri in r.stderr and "tracking=off" in r.stderr and "Traceback" not in r.stderr


def test_a_corrupted_tracking_database_is_named(tiny_data, tmp_path):
    root, store = tiny_data
    (tmp_path / "mlflow.db").write_bytes(b"not a database" * 100)
    r = run_lfcc("data", "verify", f"dataset.store={store.path}", root=tmp_path)
    assert r.returncode == 2 and str(tmp_path / "mlflow.db") in r.stderr and "tracking=off" in r.stderr
    assert (tmp_path / "mlflow.db").read_bytes() == b"not a database" * 100  # left for the user to look at


RACE = """import sys, time
from hydra import compose, initialize_config_dir
from pipeline import config, tracking
from pipeline.paths import CONF_DIR
config.register()
with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
    cfg = compose(config_name="data", overrides=["paths.root=" + sys.argv[1]])
while time.time() < float(sys.argv[2]):
    time.sleep(0.001)
with tracking.stage_run(cfg, "scenes") as run:
    run.log_metric("x", 1.0)
"""


@pytest.mark.slow
def test_stages_starting_at_once_on_a_fresh_root_share_one_database(tmp_path):
    start = time.time() + 8  # after every process has imported mlflow
    env = {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"}  # an earlier test's may linger
    procs = [subprocess.Popen([sys.executable, "-c", RACE, str(tmp_path), str(start)], stderr=subprocess.PIPE,
                              text=True, env=env) for _ in range(3)]
    errors = [p.communicate(timeout=300)[1] for p in procs]
    assert [p.returncode for p in procs] == [0, 0, 0], "\n".join(e[-1500:] for e in errors)
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=f"sqlite:///{tmp_path / 'mlflow.db'}")
    assert len(client.search_runs([client.get_experiment_by_name("lfcc").experiment_id])) == 3
