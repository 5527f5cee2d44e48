"""MLflow tracking for every stage: the only module that imports mlflow.

A stage run is an MLflow run; a run started while another is active (a pipeline such
as `lfcc data` or `lfcc demo`) is nested under it. Runs log the resolved config (as
params and as config.yaml), versions as tags, metrics in batches, and artifacts.
Default store: sqlite:///<root>/mlflow.db with artifacts under <root>/mlruns;
$MLFLOW_TRACKING_URI (or tracking.uri) wins. The first contact with a store is quick and
checked: a server that does not answer in PROBE_TIMEOUT_S or a database that cannot be read
stops the stage with a UserInputError saying how to fix it (or `tracking=off`), and a fresh
sqlite database is created under a file lock, so stages starting at once do not race.
"""
from __future__ import annotations

import contextlib
import logging
import os
import time
from pathlib import Path
from typing import Any, Iterator

from omegaconf import DictConfig, OmegaConf

from pipeline import locks
from pipeline.dotted import flatten
from pipeline.errors import UserInputError
from pipeline.paths import Paths
from pipeline.versions import versions

log = logging.getLogger(__name__)
PROBE_TIMEOUT_S = 5
_reached: set[str] = set()  # tracking URIs this process has contacted


def tracking_uri(tracking_cfg, paths: Paths) -> str:
    if tracking_cfg.uri:
        return tracking_cfg.uri
    if os.environ.get("MLFLOW_TRACKING_URI"):
        return os.environ["MLFLOW_TRACKING_URI"]
    return f"sqlite:///{paths.root / 'mlflow.db'}"


class Run:
    """One MLflow run: buffered metrics, params, artifacts."""

    def __init__(self, run_id: str | None, batch: int):
        self.run_id = run_id
        self._batch = batch
        self._pending: list = []

    @property
    def active(self) -> bool:
        return self.run_id is not None

    def log_metric(self, key: str, value: float, step: int = 0) -> None:
        if not self.active:
            return
        from mlflow.entities import Metric

        self._pending.append(Metric(key, float(value), int(time.time() * 1000), int(step)))
        if len(self._pending) >= self._batch:
            self.flush()

    def log_metrics(self, metrics: dict[str, float], step: int = 0) -> None:
        for k, v in metrics.items():
            self.log_metric(k, v, step)

    def flush(self) -> None:
        if not (self.active and self._pending):
            return
        from mlflow.tracking import MlflowClient

        client = MlflowClient()
        for i in range(0, len(self._pending), 1000):
            client.log_batch(self.run_id, metrics=self._pending[i:i + 1000])
        self._pending = []

    def log_params(self, params: dict[str, Any]) -> None:
        if self.active:
            import mlflow

            mlflow.log_params({k: str(v)[:6000] for k, v in params.items()})

    def set_tags(self, tags: dict[str, Any]) -> None:
        if self.active:
            import mlflow

            mlflow.set_tags({k: str(v) for k, v in tags.items()})

    def log_artifact(self, path: Path, artifact_path: str | None = None) -> None:
        if not self.active:
            return
        import mlflow

        path = Path(path)
        if path.is_dir():
            mlflow.log_artifacts(str(path), artifact_path)
        elif path.exists():
            mlflow.log_artifact(str(path), artifact_path)

    def log_text(self, text: str, name: str) -> None:
        if self.active:
            import mlflow

            mlflow.log_text(text, name)


def _experiment_id(name: str, paths: Paths) -> str:
    import mlflow

    exp = mlflow.get_experiment_by_name(name)
    if exp is not None:
        return exp.experiment_id
    return mlflow.create_experiment(name, artifact_location=paths.mlruns.as_uri())


def _sqlite_file(uri: str) -> Path | None:
    return Path(uri[len("sqlite:///"):]) if uri.startswith("sqlite:///") else None


@contextlib.contextmanager
def _quick_requests() -> Iterator[None]:
    """MLflow's HTTP requests with a short timeout and no retries (its defaults wait minutes), unless the
    user set them."""
    quick = {"MLFLOW_HTTP_REQUEST_TIMEOUT": str(PROBE_TIMEOUT_S), "MLFLOW_HTTP_REQUEST_MAX_RETRIES": "0"}
    added = {k: v for k, v in quick.items() if k not in os.environ}
    os.environ.update(added)
    try:
        yield
    finally:
        for k in added:
            os.environ.pop(k, None)


def _reason(err: Exception) -> str:
    """What went wrong, in a few words (MLflow's HTTP errors carry urllib3's whole retry story)."""
    text = str(err)
    for marker, reason in (("Connection refused", "connection refused"), ("NameResolution", "unknown host"),
                           ("timed out", f"no answer in {PROBE_TIMEOUT_S} s"),
                           ("Timeout", f"no answer in {PROBE_TIMEOUT_S} s")):
        if marker in text:
            return reason
    return f"{type(err).__name__}: {(text.strip().splitlines() or [''])[0][:200]}"


def _first_contact(uri: str) -> None:
    """Reach the tracking store once per process, quickly; a fresh sqlite database is made under a lock."""
    from mlflow.tracking import MlflowClient

    if uri in _reached:
        return
    db = _sqlite_file(uri)
    creating = locks.exclusive(db.parent, "tracking database", wait=True, name=f".{db.name}.lock") if db \
        else contextlib.nullcontext()
    try:
        with creating, _quick_requests():
            MlflowClient(uri).search_experiments(max_results=1)
    except Exception as err:  # noqa: BLE001 (MLflow, SQLAlchemy and requests each raise their own)
        reason = _reason(err)
        if db:
            raise UserInputError(f"the tracking database {db} cannot be used ({reason}): move it away (the next "
                                 f"run makes a new one) or run without tracking: tracking=off") from None
        raise UserInputError(f"the tracking server {uri} cannot be reached ({reason}): start it, fix tracking.uri "
                             f"(or $MLFLOW_TRACKING_URI), or run without tracking: tracking=off") from None
    _reached.add(uri)


def _connect(cfg: DictConfig) -> Paths:
    import mlflow

    paths = Paths.from_config(cfg.paths)
    logging.getLogger("alembic").setLevel(logging.WARNING)
    paths.root.mkdir(parents=True, exist_ok=True)
    uri = tracking_uri(cfg.tracking, paths)
    _first_contact(uri)
    user_uri = os.environ.get("MLFLOW_TRACKING_URI")
    mlflow.set_tracking_uri(uri)
    if user_uri is None:  # mlflow exports the URI to the environment; keep it from leaking into later runs
        os.environ.pop("MLFLOW_TRACKING_URI", None)
    return paths


@contextlib.contextmanager
def stage_run(cfg: DictConfig, stage: str, run_name: str | None = None, parent_run_id: str | None = None,
              tags: dict[str, Any] | None = None) -> Iterator[Run]:
    """An MLflow run for one stage: nested under the active run if any, else under parent_run_id if given."""
    tcfg = cfg.tracking
    if not tcfg.enabled:
        yield Run(None, tcfg.metric_batch)
        return
    import mlflow

    paths = _connect(cfg)
    nested = mlflow.active_run() is not None
    if not nested:
        mlflow.set_experiment(experiment_id=_experiment_id(tcfg.experiment, paths))
    if nested or not (parent_run_id and _run_exists(parent_run_id)):
        parent_run_id = None
    name = run_name or tcfg.run_name or stage
    with mlflow.start_run(run_name=name, nested=nested, parent_run_id=parent_run_id) as active:
        run = Run(active.info.run_id, tcfg.metric_batch)
        resolved = OmegaConf.to_container(cfg, resolve=True)
        run.log_params(flatten(resolved))
        run.log_text(OmegaConf.to_yaml(resolved), "config.yaml")
        run.set_tags({"lfcc.stage": stage, **(tags or {}), **{f"version.{k}": v for k, v in versions().items()}})
        try:
            yield run
        except BaseException:
            run.flush()
            mlflow.set_tag("lfcc.status", "failed")
            raise
        run.flush()
        mlflow.set_tag("lfcc.status", "finished")


def _run_exists(run_id: str) -> bool:
    from mlflow.exceptions import MlflowException
    from mlflow.tracking import MlflowClient

    try:
        return MlflowClient().get_run(run_id).info.lifecycle_stage == "active"
    except MlflowException:
        return False


def log_to_run(cfg: DictConfig, run_id: str | None, metrics: dict[str, float], artifacts: list[Path] = (),
               artifact_path: str | None = None) -> bool:
    """Add metrics and artifacts to an existing run (a model's training run); False if there is no such run."""
    if not (cfg.tracking.enabled and run_id):
        return False
    from mlflow.entities import Metric
    from mlflow.tracking import MlflowClient

    _connect(cfg)
    if not _run_exists(run_id):
        return False
    client = MlflowClient()
    now = int(time.time() * 1000)
    client.log_batch(run_id, metrics=[Metric(k, float(v), now, 0) for k, v in metrics.items()])
    for path in artifacts:
        client.log_artifact(run_id, str(path), artifact_path)
    return True


def download_artifact(cfg: DictConfig, run_id: str, artifact: str, dst: Path) -> Path:
    """One artifact of a run, copied to dst (a folder); raises FileNotFoundError naming the run."""
    import mlflow
    from mlflow.exceptions import MlflowException

    _connect(cfg)
    dst.mkdir(parents=True, exist_ok=True)
    try:
        return Path(mlflow.artifacts.download_artifacts(run_id=run_id, artifact_path=artifact, dst_path=str(dst)))
    except (MlflowException, OSError) as err:
        uri = tracking_uri(cfg.tracking, Paths.from_config(cfg.paths))
        raise FileNotFoundError(f"run {run_id} has no artifact {artifact!r} in {uri}: {err}") from None


def find_runs(cfg: DictConfig, stage: str) -> list[dict]:
    """Finished runs of one stage in the configured experiment, newest first: run_id, name, tags, metrics."""
    if not cfg.tracking.enabled:
        return []
    import mlflow

    _connect(cfg)
    exp = mlflow.get_experiment_by_name(cfg.tracking.experiment)
    if exp is None:
        return []
    runs = mlflow.search_runs([exp.experiment_id], output_format="list", order_by=["attributes.start_time DESC"],
                              filter_string=f"tags.`lfcc.stage` = '{stage}' and tags.`lfcc.status` = 'finished'")
    return [{"run_id": r.info.run_id, "name": r.info.run_name, "tags": dict(r.data.tags),
             "metrics": dict(r.data.metrics), "start_time": r.info.start_time} for r in runs]
