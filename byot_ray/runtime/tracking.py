"""MLflow: one run per training run, params = the flattened resolved config.

Tracking URI: ``mlflow.tracking_uri`` in the config, else ``$MLFLOW_TRACKING_URI``, else
a local SQLite store ``sqlite:///mlruns/mlflow.db`` with artifacts under ``mlruns/artifacts``.
A resumed run re-opens the same MLflow run id, so its curves continue.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
import time
from pathlib import Path
from typing import Any

from byot_ray.config import Config, ConfigError, flatten, to_dict
from byot_ray.files import sqlite_artifact_location
from byot_ray.redaction import redact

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

#: MLflow 3.18 lays out the runs charts by key prefix, sections A-Z ("distill/kl" before
#: "eval"); the primary metric does not change that. Its saved views (the runs tab's "Views"
#: menu: experiment tags ``mlflow.sharedViewState.<id>``, opened by
#: ``?viewStateShareKey=<id>``) keep a section order and chart list of their own, so byot_ray
#: keeps one view, :data:`VIEW_NAME`, in each experiment: the aggregate normalised scores
#: first, then the per-game normalised scores, the raw scores, train/, distill/, perf/
#: (:func:`view_state`). Each run adds the sections of the metrics it logs; the link printed
#: at the end of a run opens it (:func:`ui_link`).
VIEW_ID = "byot_ray"
VIEW_TAG = f"mlflow.sharedViewState.{VIEW_ID}"
VIEW_NAME = "byot_ray: normalised scores first"
VIEW_MAX_CHARS = 20_000  # an experiment tag's value, and MLflow 3.18's limit for a saved view
MODEL_METRICS, SYSTEM_METRICS = "Model metrics", "System metrics"  # MLflow's names: no prefix, system/
SECTIONS_FIRST = ("eval", "eval/hns", "eval/ens", "eval/score", "eval/score_ci_low", "eval/score_ci_high")
SECTION_GROUPS = ("eval", "train", "distill", "ppo")  # then the other prefixes A-Z, then perf/
AGGREGATE_STATS = ("iqm", "median", "mean", "capped_mean")
#: The runs table's columns in a view without any: MLflow 3.18's defaults.
DEFAULT_COLUMNS = ["attributes.`Source`", "attributes.`Models`", "attributes.`Dataset`"]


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
        import mlflow  # deferred: 4.9 s to import (measured), only where a run is tracked

        self.mlflow = mlflow
        self.uri = tracking_uri(cfg)
        mlflow.set_tracking_uri(self.uri)
        exp = mlflow.get_experiment_by_name(cfg.mlflow.experiment)
        if exp is None:
            # a SQLite store keeps its artifacts beside it (in the config or $MLFLOW_TRACKING_URI)
            exp_id = mlflow.create_experiment(cfg.mlflow.experiment, artifact_location=sqlite_artifact_location(self.uri),
                                              tags=EXPERIMENT_TAGS)
        else:
            exp_id = exp.experiment_id
            missing = {k: v for k, v in EXPERIMENT_TAGS.items() if k not in exp.tags}
            for k, v in missing.items():  # a store made before these tags
                mlflow.tracking.MlflowClient(self.uri).set_experiment_tag(exp_id, k, v)
        self.exp_id = exp_id
        self.view_keys: set[str] = set()  # what the experiment's view holds (placed(keys))
        self.seen_keys: set[str] = set()
        self.update_view(set(), create_only=True)  # so the printed link always opens
        self.last_steps: dict[str, int] = {}  # key -> the last step it was logged at
        if run_id is not None:
            self.run = mlflow.start_run(run_id=run_id)
            self.resumed = True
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
        """The last step at which ``key`` was logged: by this process, or (resumed runs) by
        the processes before it, read once from the store; -1 if never."""
        if key not in self.last_steps:
            history = self.mlflow.tracking.MlflowClient(self.uri).get_metric_history(self.run_id, key) \
                if self.resumed else []
            self.last_steps[key] = max((m.step for m in history), default=-1)
        return self.last_steps[key]

    def log_metrics(self, metrics: dict[str, float], step: int) -> None:
        """Log at ``step``. A (key, step) logged before keeps its first value instead of a
        second one: the run went back to an older checkpoint and repeats iterations, after a
        restart (resumed) or in this process (a central actor restored, ``restore_central``)."""
        clean = {k: float(v) for k, v in metrics.items()
                 if v is not None and not (isinstance(v, float) and math.isnan(v))}
        clean = {k: v for k, v in clean.items() if step > self.logged_until(k)}
        self.last_steps.update({k: int(step) for k in clean})
        if clean:
            self.mlflow.log_metrics(clean, step=int(step))
            new = clean.keys() - self.seen_keys
            if new:
                self.seen_keys |= new
                self.update_view(new)

    def update_view(self, keys: set[str], create_only: bool = False) -> None:
        """Make the experiment's saved view (:data:`VIEW_TAG`) place ``keys`` too: rewritten
        when they add a section or an aggregate chart, merged with what other runs added."""
        if keys and placed(keys) <= self.view_keys:
            return
        client = self.mlflow.tracking.MlflowClient(self.uri)
        old = client.get_experiment(self.exp_id).tags.get(VIEW_TAG)
        known = view_keys(old)
        self.view_keys = known | placed(keys)
        if old is not None and (create_only or self.view_keys == known):
            return
        now = int(time.time() * 1000)
        value = json.dumps({"name": VIEW_NAME, "createdAt": _view_created(old) or now, "updatedAt": now,
                            "state": json.dumps(view_state(self.view_keys), separators=(",", ":"))},
                           separators=(",", ":"))
        if len(value) <= VIEW_MAX_CHARS:  # else (hundreds of prefixes) the view keeps its last layout
            client.set_experiment_tag(self.exp_id, VIEW_TAG, value)

    def log_artifact(self, path: str | Path, artifact_path: str | None = None) -> None:
        self.mlflow.log_artifact(str(path), artifact_path=artifact_path)

    def set_tags(self, tags: dict[str, Any]) -> None:
        self.mlflow.set_tags({k: str(v) for k, v in tags.items()})

    def tag_resume(self, changes: dict[str, tuple], iteration: int) -> None:
        """What a resume changed, as ``resume/<key>`` tags ("saved -> now"): MLflow params are
        written once and never change, so they keep the values the run started with."""
        self.set_tags({f"resume/{k}": _param(f"{old!r} -> {new!r} (resumed at iteration {iteration})")
                       for k, (old, new) in changes.items()})

    def finish(self, status: str = "FINISHED") -> None:
        self.mlflow.end_run(status=status)


def chart_section(key: str) -> str:
    """The charts section MLflow 3.18 puts a metric in (``extractChartSectionName``): its key
    up to the last ``/``; keys without one go to "Model metrics", ``system/*`` to "System metrics"."""
    head = key.rpartition("/")[0]
    return MODEL_METRICS if not head else SYSTEM_METRICS if head == "system" else head


def _section_rank(name: str) -> tuple:
    if name in SECTIONS_FIRST:
        return 0, SECTIONS_FIRST.index(name), False, name
    if name in (MODEL_METRICS, SYSTEM_METRICS):  # last, as MLflow puts them
        return 4, 0, name != MODEL_METRICS, name
    top = name.split("/")[0]
    if top in SECTION_GROUPS:  # train/return before train/ppo/*
        return 1, SECTION_GROUPS.index(top), name != "train/return", name
    return (3 if top == "perf" else 2), 0, False, name


def _aggregate_rank(key: str) -> tuple:
    """eval/hns_iqm, _median, _mean, _capped_mean, then eval/ens_*, then the other eval/* aggregates."""
    m = re.fullmatch(r"eval/(\w+?)_(capped_mean|iqm|median|mean)", key)
    if m is None:
        return 3, key, 0
    norm, stat = m.groups()
    return {"hns": 0, "ens": 1}.get(norm, 2), norm, AGGREGATE_STATS.index(stat)


def _stand_in(key: str) -> str:
    """What a view keeps of a metric: its own key for an aggregate (a chart of section
    ``eval``), else ``<section>/*`` (``*`` for "Model metrics"), which lands in the same section."""
    section = chart_section(key)
    if section == "eval":
        return key
    return "*" if section == MODEL_METRICS else "system/*" if section == SYSTEM_METRICS else f"{section}/*"


def placed(keys) -> set[str]:
    """The view's share of ``keys``: a section each, and a chart for each aggregate."""
    return {_stand_in(k) for k in keys}


def view_state(keys) -> dict:
    """The saved view's state (MLflow 3.18's runs page UI state, ``ExperimentPageUIState``):
    the sections of ``keys`` in byot_ray's order (``isAccordionReordered`` keeps MLflow from
    sorting them again), the aggregate charts (section ``eval``) in the order iqm, median,
    mean, capped mean; MLflow adds the other charts (sorted within their section) and puts
    sections this view does not name last. The runs table also shows the ``*_iqm`` columns."""
    sections = sorted({chart_section(k) for k in keys}, key=_section_rank)
    sid = {s: f"{VIEW_ID}:{s}" for s in sections}
    aggregates = sorted((k for k in keys if chart_section(k) == "eval"), key=_aggregate_rank)
    charts = [{"uuid": f"{VIEW_ID}:{k}", "type": "LINE", "runsCountToCompare": 10, "metricSectionId": sid["eval"],
               "deleted": False, "isGenerated": True, "displayName": k.split("/")[-1], "metricKey": k,
               "lineSmoothness": 0, "xAxisScaleType": "linear", "scaleType": "linear", "range": {},
               "xAxisKey": "step", "selectedXAxisMetricKey": "", "yAxisKey": "metric", "yAxisExpressions": [],
               "ignoreOutliers": False, "useGlobalXaxisKey": True, "useGlobalLineSmoothing": True}
              for k in aggregates]
    return {"compareRunSections": [{"uuid": sid[s], "name": s, "display": True, "isReordered": False}
                                   for s in sections],
            "compareRunCharts": charts,
            "isAccordionReordered": bool(sections),  # an empty view: MLflow's own order
            "selectedColumns": DEFAULT_COLUMNS + [f"metrics.`{k}`" for k in aggregates if k.endswith("_iqm")]}


def view_keys(tag_value: str | None) -> set[str]:
    """:func:`placed` of the keys a saved view made by :func:`view_state` holds (to merge
    what other runs added); an unreadable view holds none."""
    try:
        state = json.loads(json.loads(tag_value)["state"])
        names = {s["name"] for s in state["compareRunSections"]} - {"eval"}
        charts = {c["metricKey"] for c in state["compareRunCharts"]}
    except (TypeError, ValueError, KeyError):
        return set()
    return placed({"x" if n == MODEL_METRICS else "system/x" if n == SYSTEM_METRICS else f"{n}/x"
                   for n in names} | charts)


def _view_created(tag_value: str | None) -> int | None:
    try:
        return int(json.loads(tag_value)["createdAt"])
    except (TypeError, ValueError, KeyError):
        return None


def ui_link(base_url: str, experiment_id: str, charts: bool = True) -> str:
    """The MLflow UI address of an experiment's byot_ray view (:data:`VIEW_ID`), on its
    charts (else its runs table), in the "Model training" view (MLflow 3.18's per-browser
    GenAI/Model training switch otherwise wins over the experiment's kind)."""
    mode = "&compareRunsMode=CHART" if charts else ""
    return (f"{base_url.rstrip('/')}/#/experiments/{experiment_id}/runs?viewStateShareKey={VIEW_ID}{mode}"
            "&workflowType=machine_learning")


def ui_hint(uri: str, experiment_id: str) -> str:
    """How to look at a run's experiment in the MLflow UI, for the end of a run."""
    if uri.startswith(("http://", "https://")):
        return f"MLflow UI: {ui_link(redact(uri), experiment_id)}"
    return (f"MLflow UI: mlflow ui --backend-store-uri {redact(uri)} --host 127.0.0.1, then "
            f"{ui_link('http://127.0.0.1:5000', experiment_id)}")


def require_run(uri: str, run_id: str, run_dir) -> None:
    """A resumed run continues its MLflow run: refuse (naming both) a store that lacks it."""
    import mlflow  # deferred: 4.9 s to import (measured), only where a run is tracked
    from mlflow.exceptions import MlflowException  # deferred with mlflow

    try:
        mlflow.tracking.MlflowClient(uri).get_run(run_id)
    except MlflowException:
        raise ConfigError(f"mlflow.tracking_uri: the unfinished run {str(run_dir)!r} logs to MLflow run {run_id}, "
                          f"which the store {redact(uri)} does not hold; resume it with the store it was "
                          "started with, or start a new run with checkpoint.resume=false") from None


#: The service addresses only the driver connects with: actors get them redacted (:func:`actor_config`)
SECRET_KEYS = (("mlflow", "tracking_uri"), ("runtime", "ray_address"))


def _redacted(value: Any) -> Any:
    if isinstance(value, str):
        return redact(value)
    if isinstance(value, dict):
        return {k: _redacted(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_redacted(v) for v in value]
    return value


def public_config(cfg: Config) -> dict:
    """The config as a dict with every credential in its strings replaced by ``***``
    (``byot_ray.redaction.redact``): what goes to MLflow params and the run folder's
    config.yaml."""
    return _redacted(to_dict(cfg))


def actor_config(cfg: Config) -> Config:
    """The config the run's actors receive. Only the driver connects to Ray and MLflow, so
    those addresses reach the actors redacted, and no actor needs a secret from the
    environment either; what actors do read (e.g. ``offline_pd.dataset``) stays as given."""
    sections = {name: dataclasses.replace(getattr(cfg, name), **{key: _redacted(getattr(getattr(cfg, name), key))})
                for name, key in SECRET_KEYS}
    return dataclasses.replace(cfg, **sections)


def _param(v: Any) -> str:
    s = str(v)
    return s if len(s) <= 6000 else s[:5997] + "..."
