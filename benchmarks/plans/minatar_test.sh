#!/usr/bin/env bash
# The test seeds of the MinAtar learning benchmark, run once, after the tuning
# (benchmarks/plans/minatar_tuning.sh, then benchmarks/plans/minatar_confirm.sh) has decided
# every family's setting and CHOSEN in benchmarks/learning_minatar.py holds each as its method
# overlay. Nothing here chooses anything: the methods are TEST_METHODS and the ablations of
# BYOT's choice, at 983,040 steps per game, each unit's final policy played for 256 games.
#
# Seeds 100-102 first for the table and the ablations, then 103-104 for the table, so the
# plan stops anywhere with whole seeds and goes on where it stopped (each line trains only
# what the cache lacks and adds each finished unit to the committed snapshot):
#
#     bash benchmarks/plans/minatar_test.sh        # from the repository root
#
# Then the committed JSON, figures and tables: docs/results/learning.md and docs/models.md.
set -euo pipefail
cd "$(dirname "$0")/../.."
PY=${PY:-.venv/bin/python}
# refuses (and stops the plan) while a family is undecided
"$PY" benchmarks/learning_minatar.py --choose
table() {  # table SEEDS...: TEST_METHODS (the fixed rows and the choices) on those test seeds
  "$PY" benchmarks/learning_minatar.py --seeds "$@" --no-progress --write-snapshot \
    --out "/tmp/test_table_$1.json" --plot "/tmp/test_table_$1.png"
}
ablations() {  # ablations SEEDS...: each variant of BYOT's choice, beside it and the experts
  "$PY" benchmarks/learning_minatar.py --seeds "$@" --no-progress --write-snapshot \
    --methods "$("$PY" -c 'import runpy; print(runpy.run_path("benchmarks/learning_minatar.py")["ABLATED"])')" \
    ablation_resnet ablation_shared_decoder ablation_one_hot ablation_centroid ppo_experts \
    --out "/tmp/test_ablations_$1.json" --plot "/tmp/test_ablations_$1.png"
}
timing() {  # the ablations' cost column: one iteration of each variant and the setting, side by side
  "$PY" benchmarks/learning_minatar.py --time-iterations 2 \
    --methods "$("$PY" -c 'import runpy; print(runpy.run_path("benchmarks/learning_minatar.py")["ABLATED"])')" \
    ablation_resnet ablation_shared_decoder ablation_one_hot ablation_centroid
}
table 100 101 102
ablations 100 101 102
timing
table 100 101 102 103 104
echo "[minatar_test] done"
