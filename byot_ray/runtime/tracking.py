"""MLflow: one run per training run, params = the flattened resolved config.

Tracking URI: ``mlflow.tracking_uri`` in the config, else ``$MLFLOW_TRACKING_URI``, else
a local SQLite store ``sqlite:///mlruns/mlflow.db`` with artifacts under ``mlruns/artifacts``.
A resumed run re-opens the same MLflow run id, so its curves continue.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

from byot_ray.config import Config, flatten, to_dict

DEFAULT_STORE = Path("mlruns")
#: MLflow 3 opens an experiment without a kind in its GenAI view ("Evaluations", traces);
#: this kind marks it as a "Machine learning" experiment (runs table, metric charts).
#: MLflow 3.18's per-browser GenAI / Model training switch (GenAI by default) wins over
#: the kind, so the link printed at the end of a run selects the view (:func:`ui_link`);
#: scripts/mlflow_ui_screenshot.sh shows both.
EXPERIMENT_KIND_TAG = "mlflow.experimentKind"
PRIMARY_METRIC_TAG = "mlflow.experiment.primaryMetric.name"  # set per suite: eval/<hns|ens>_iqm
EXPERIMENT_TAGS = {EXPERIMENT_KIND_TAG: "custom_model_development",
                   "mlflow.note.content": (
                       "byot_ray runs. Compare first: eval/hns_iqm or eval/ens_iqm (aggregate "
                       "normalised score, step = env steps per game) and the per-game eval/hns/<game> "
                       "or eval/ens/<game>; figures and the per-game table are each run's report/ "
                       "artifacts (python -m byot_ray.report).")}


def tracking_uri(cfg: Config) -> str:
    if cfg.mlflow.tracking_uri:
        return cfg.mlflow.tracking_uri
    if os.environ.get("MLFLOW_TRACKING_URI"):
        return os.environ["MLFLOW_TRACKING_URI"]
    DEFAULT_STORE.mkdir(parents=True, exist_ok=True)
    return f"sqlite:///{DEFAULT_STORE.resolve() / 'mlflow.db'}"


class Tracker:
    """A thin wrapper that keeps MLflow calls in one place (and out of the BYOT loop)."""

    def __init__(self, cfg: Config, run_id: str | None = None, run_name: str | None = None):
        import mlflow

        self.mlflow = mlflow
        self.uri = tracking_uri(cfg)
        mlflow.set_tracking_uri(self.uri)
        exp = mlflow.get_experiment_by_name(cfg.mlflow.experiment)
        if exp is None:
            # A SQLite store keeps its artifacts beside it, however the store was named (in the
            # config or $MLFLOW_TRACKING_URI): MLflow's default is ./mlruns of whatever folder the
            # first run started in, and a report then loses them when that folder goes.
            artifact_location = None
            if self.uri.startswith("sqlite:///"):
                artifact_location = (Path(self.uri[len("sqlite:///"):]).resolve().parent / "artifacts").as_uri()
            exp_id = mlflow.create_experiment(cfg.mlflow.experiment, artifact_location=artifact_location,
                                              tags=EXPERIMENT_TAGS)
        else:
            exp_id = exp.experiment_id
            missing = {k: v for k, v in EXPERIMENT_TAGS.items() if k not in exp.tags}
            for k, v in missing.items():  # a store made before these tags
                mlflow.tracking.MlflowClient(self.uri).set_experiment_tag(exp_id, k, v)
        self.last_steps: dict[str, int] | None = None  # resumed: key -> last step already logged
        if run_id is not None:
            self.run = mlflow.start_run(run_id=run_id)
            self.resumed = True
            self.last_steps = {}
        else:
            self.run = mlflow.start_run(experiment_id=exp_id, run_name=run_name)
            self.resumed = False
            params = {k: _param(v) for k, v in flatten(public_config(cfg)).items()}
            items = list(params.items())
            for i in range(0, len(items), 100):  # MLflow's batch limit
                mlflow.log_params(dict(items[i:i + 100]))
        self.run_id = self.run.info.run_id

    def set_primary_metric(self, key: str) -> None:
        """The metric the MLflow UI puts first (its section leads the charts view), unless
        the experiment already names one."""
        client = self.mlflow.tracking.MlflowClient(self.uri)
        exp_id = self.run.info.experiment_id
        if PRIMARY_METRIC_TAG not in client.get_experiment(exp_id).tags:
            client.set_experiment_tag(exp_id, PRIMARY_METRIC_TAG, key)

    def logged_until(self, key: str) -> int:
        """The last step at which ``key`` was logged before this process (resumed runs)."""
        if key not in self.last_steps:
            history = self.mlflow.tracking.MlflowClient(self.uri).get_metric_history(self.run_id, key)
            self.last_steps[key] = max((m.step for m in history), default=-1)
        return self.last_steps[key]

    def log_metrics(self, metrics: dict[str, float], step: int) -> None:
        """Log at ``step``; in a resumed run a (key, step) logged before the crash (the run
        went back to an older checkpoint) keeps its first value instead of a second one."""
        clean = {k: float(v) for k, v in metrics.items()
                 if v is not None and not (isinstance(v, float) and math.isnan(v))}
        if self.last_steps is not None:
            clean = {k: v for k, v in clean.items() if step > self.logged_until(k)}
            self.last_steps.update({k: int(step) for k in clean})
        if clean:
            self.mlflow.log_metrics(clean, step=int(step))

    def log_artifact(self, path: str | Path, artifact_path: str | None = None) -> None:
        self.mlflow.log_artifact(str(path), artifact_path=artifact_path)

    def set_tags(self, tags: dict[str, Any]) -> None:
        self.mlflow.set_tags({k: str(v) for k, v in tags.items()})

    def finish(self, status: str = "FINISHED") -> None:
        self.mlflow.end_run(status=status)


def ui_link(base_url: str, experiment_id: str) -> str:
    """The MLflow UI address of an experiment on its "Model training" view (MLflow 3.18's
    per-browser GenAI/Model training switch otherwise wins over the experiment's kind)."""
    return f"{base_url.rstrip('/')}/#/experiments/{experiment_id}/runs?workflowType=machine_learning"


def ui_hint(uri: str, experiment_id: str) -> str:
    """How to look at a run's experiment in the MLflow UI, for the end of a run."""
    from byot_ray.runtime.connect import redact

    if uri.startswith(("http://", "https://")):
        return f"MLflow UI: {ui_link(redact(uri), experiment_id)}"
    return (f"MLflow UI: mlflow ui --backend-store-uri {redact(uri)} --host 127.0.0.1, then "
            f"{ui_link('http://127.0.0.1:5000', experiment_id)}")


def require_run(uri: str, run_id: str, run_dir) -> None:
    """A resumed run continues its MLflow run: refuse (naming both) a store that lacks it."""
    import mlflow
    from mlflow.exceptions import MlflowException

    from byot_ray.config import ConfigError
    from byot_ray.runtime.connect import redact

    try:
        mlflow.tracking.MlflowClient(uri).get_run(run_id)
    except MlflowException:
        raise ConfigError(f"mlflow.tracking_uri: the unfinished run {str(run_dir)!r} logs to MLflow run {run_id}, "
                          f"which the store {redact(uri)} does not hold; resume it with the store it was "
                          "started with, or start a new run with checkpoint.resume=false") from None


SECRET_KEYS = (("mlflow", "tracking_uri"), ("runtime", "ray_address"))  # URIs may carry a password


def public_config(cfg: Config) -> dict:
    """The config as a dict with passwords in its service URIs replaced by ``***``: what
    goes to MLflow params and the run folder's config.yaml."""
    from byot_ray.runtime.connect import redact

    d = to_dict(cfg)
    for section, key in SECRET_KEYS:
        if d[section][key]:
            d[section][key] = redact(d[section][key])
    return d


def _param(v: Any) -> str:
    s = str(v)
    return s if len(s) <= 6000 else s[:5997] + "..."
