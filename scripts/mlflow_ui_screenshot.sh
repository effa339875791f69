#!/usr/bin/env bash
# Screenshots of the MLflow UI as a researcher opens a byot_ray experiment, to check that
# it opens on the "Model training" view (runs and metric charts), not MLflow 3's GenAI view.
# byot_ray creates its experiments with mlflow.experimentKind=custom_model_development
# (byot_ray.runtime.tracking.EXPERIMENT_TAGS); MLflow 3.18 lets a per-browser switch
# ("mlflow.workflowType" in local storage, GenAI by default) override that kind, so the
# link byot_ray prints carries ?workflowType=machine_learning (tracking.ui_link).
# MLflow 3.18 orders the metric charts by key prefix (distill/ before eval/); the link also
# opens the experiment's saved view "byot_ray" (experiment tag mlflow.sharedViewState.byot_ray,
# ?viewStateShareKey=byot_ray, tracking.view_state), which puts eval/<norm>_iqm and the
# per-game eval/<norm>/<game> first.
#
#   scripts/mlflow_ui_screenshot.sh TRACKING_URI EXPERIMENT OUT_DIR
#
# Needs Debian's chromium (apt-get update && apt-get install -y chromium). The UI binds
# 127.0.0.1 only and is stopped at the end (it can take minutes to start on a busy
# machine). Writes, each from a fresh browser profile:
#   OUT_DIR/plain.png           #/experiments/ID          (what a bare link opens on: GenAI)
#   OUT_DIR/charts.png          the link byot_ray prints  (the view's charts: scores first)
#   OUT_DIR/table.png           the view's runs table     (with the eval/<norm>_iqm column)
#   OUT_DIR/charts_default.png  charts without the view   (MLflow's order: by key prefix)
# and prints the experiment's kind tag and the view's section order.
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
import json
from byot_ray.runtime.tracking import VIEW_TAG
view = exp.tags.get(VIEW_TAG)
if view is None:
    print(f"no saved view {VIEW_TAG} (an experiment byot_ray has not logged to since it keeps one)", file=sys.stderr)
else:
    state = json.loads(json.loads(view)["state"])
    print(f"{VIEW_TAG}: sections " + ", ".join(s["name"] for s in state["compareRunSections"])
          + "; first charts " + ", ".join(c["metricKey"] for c in state["compareRunCharts"]), file=sys.stderr)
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
browse() {  # URL SIZE ARGS...: headless Chromium on URL, from a new empty profile (no remembered view)
  local profile url=$1 size=$2
  shift 2
  profile=$(mktemp -d -p "$profiles")
  chromium --headless --no-sandbox --disable-gpu --disable-quic --no-first-run \
    --disable-background-networking --disable-component-update --disable-sync \
    --user-data-dir="$profile" --window-size="$size" --virtual-time-budget=60000 \
    --hide-scrollbars "$@" "$url" 2>/dev/null
}
shot() {  # URL FILE [WIDTH,HEIGHT]
  browse "$1" "${3:-1600,1000}" --screenshot="$2" >/dev/null
  [ -s "$2" ] || { echo "no screenshot of $1" >&2; exit 1; }
  echo "wrote $2 ($1)"
}
sections() {  # URL: the charts sections as the page lays them out, and its first charts
  browse "$1" 1600,2000 --dump-dom | "$py" -c 'import re, sys
dom = sys.stdin.read()
found = re.findall(r"white-space: pre;\">([^<]+)</div><div class=\"[^\"]*\" style=\"[^\"]*\">\((\d+)\)</div>", dom)
print("  sections: " + ", ".join(f"{name} ({n})" for name, n in found))
print("  first charts: " + ", ".join(re.findall(r"<h4 [^>]*title=\"([^\"]+)\"", dom)[:6]))
sys.exit(0 if found else "  (no chart sections found)")'
}
base="http://127.0.0.1:$port"
link() {  # CHARTS(True|False): a link to the experiment's byot_ray view
  "$py" -c 'import sys; from byot_ray.runtime.tracking import ui_link
print(ui_link(sys.argv[1], sys.argv[2], charts=sys.argv[3] == "True"))' "$base" "$exp_id" "$1"
}
default="$base/#/experiments/$exp_id/runs?compareRunsMode=CHART&workflowType=machine_learning"
shot "$base/#/experiments/$exp_id" "$out/plain.png"
shot "$(link True)" "$out/charts.png" 1600,2000
shot "$(link False)" "$out/table.png" 2400,1000
shot "$default" "$out/charts_default.png" 1600,2000
echo "the printed link (the byot_ray view):"
sections "$(link True)"
echo "without the view (MLflow's order):"
sections "$default"
