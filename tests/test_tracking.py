"""A stage run is an MLflow run in the sqlite store under the output root, readable back."""
import os

from hydra import compose, initialize_config_dir
from mlflow.tracking import MlflowClient

from pipeline import config, tracking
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
