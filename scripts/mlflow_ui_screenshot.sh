#!/usr/bin/env bash
# Screenshots of the MLflow UI as a researcher opens a byot_ray experiment, to check that
# it opens on the "Model training" view (runs and metric charts), not MLflow 3's GenAI view.
# byot_ray creates its experiments with mlflow.experimentKind=custom_model_development
# (byot_ray.runtime.tracking.EXPERIMENT_TAGS); MLflow 3.18 lets a per-browser switch
# ("mlflow.workflowType" in local storage, GenAI by default) override that kind, so the
# link byot_ray prints carries ?workflowType=machine_learning (tracking.ui_link).
#
#   scripts/mlflow_ui_screenshot.sh TRACKING_URI EXPERIMENT OUT_DIR
#
# Needs Debian's chromium (apt-get update && apt-get install -y chromium). The UI binds
# 127.0.0.1 only and is stopped at the end (it can take minutes to start on a busy
# machine). Writes, each from a fresh browser profile:
#   OUT_DIR/plain.png       #/experiments/ID             (what a bare link opens on)
#   OUT_DIR/experiment.png  the link byot_ray prints     (Model training: the runs table)
#   OUT_DIR/charts.png      the same, charts tab         (the metric charts)
# and prints the experiment's kind tag.
set -euo pipefail
uri=${1:?tracking URI, e.g. sqlite:///mlruns/mlflow.db}
experiment=${2:?experiment name, e.g. byot_ray}
out=${3:?output folder}
here=$(cd "$(dirname "$0")/.." && pwd)
py=${PYTHON:-$here/.venv/bin/python}
mkdir -p "$out"
port=$("$py" -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
exp_id=$("$py" - "$uri" "$experiment" <<'EOF'
import sys, mlflow
exp = mlflow.tracking.MlflowClient(sys.argv[1]).get_experiment_by_name(sys.argv[2])
if exp is None:
    sys.exit(f"no experiment {sys.argv[2]!r} in {sys.argv[1]}")
print(exp.experiment_id)
print(f"experiment {exp.name} ({exp.experiment_id}): mlflow.experimentKind = "
      f"{exp.tags.get('mlflow.experimentKind', '(none: MLflow 3 opens the GenAI view)')}", file=sys.stderr)
EOF
)
"$py" -m mlflow ui --backend-store-uri "$uri" --host 127.0.0.1 --port "$port" >"$out/mlflow_ui.log" 2>&1 &
ui_pid=$!
profiles=$(mktemp -d)
trap 'kill "$ui_pid" 2>/dev/null || true; rm -rf "$profiles"' EXIT
up=0
for _ in $(seq 300); do
  if curl -sf "http://127.0.0.1:$port/health" >/dev/null 2>&1; then up=1; break; fi
  kill -0 "$ui_pid" 2>/dev/null || break
  sleep 1
done
[ "$up" = 1 ] || { echo "the MLflow UI did not start; see $out/mlflow_ui.log" >&2; exit 1; }
shot() {  # URL FILE (a new empty profile each: no remembered view)
  local profile
  profile=$(mktemp -d -p "$profiles")
  chromium --headless --no-sandbox --disable-gpu --disable-quic --no-first-run \
    --disable-background-networking --disable-component-update --disable-sync \
    --user-data-dir="$profile" --window-size=1600,1000 --virtual-time-budget=20000 \
    --hide-scrollbars --screenshot="$2" "$1" >/dev/null 2>&1
  [ -s "$2" ] || { echo "no screenshot of $1" >&2; exit 1; }
  echo "wrote $2 ($1)"
}
base="http://127.0.0.1:$port"
link=$("$py" -c 'import sys; from byot_ray.runtime.tracking import ui_link; print(ui_link(sys.argv[1], sys.argv[2]))' "$base" "$exp_id")
shot "$base/#/experiments/$exp_id" "$out/plain.png"
shot "$link" "$out/experiment.png"
shot "$link&compareRunsMode=CHART" "$out/charts.png"
