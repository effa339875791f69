#!/usr/bin/env bash
# The confirmation step of the MinAtar tuning plan (benchmarks/plans/minatar_tuning.sh): each
# family's two best screens at 327,680 steps per game on dev seed 0 (the ledger's IQM; a
# bit-identical draw counted once) train on dev seeds 0-2 at the full 983,040 steps, beside
# the same-budget experts. The picks are printed by the benchmark itself from the committed
# units, so the rule is the plan, not a hand-made list:
#
#     .venv/bin/python benchmarks/learning_minatar.py --budget 327680 --best-screens 2
#
# Each line trains only the units the cache lacks and adds each finished unit to the
# committed snapshot, so the plan stops anywhere and goes on where it stopped:
#
#     bash benchmarks/plans/minatar_confirm.sh        # from the repository root
set -euo pipefail
cd "$(dirname "$0")/../.."
PY=${PY:-.venv/bin/python}
confirm() {  # confirm NAME METHOD [OVERRIDES...]
  local name=$1 method=$2; shift 2
  "$PY" benchmarks/learning_minatar.py --methods "$method" --seeds 0 1 2 --budget 983040 --no-progress \
    --write-snapshot --out "/tmp/confirm_$name.json" --plot "/tmp/confirm_$name.png" ${*:+--set "$@"}
}
# The single-game PPO's GAE lambda was confirmed first, since a better single-game PPO changes
# the experts, the fixed reference and every method's default: 0.8 (today's default) won
# against 0.9 and the earlier default 0.95 (docs/ppo_minatar.md)
confirm experts ppo_experts
confirm experts_lambda0.9 ppo_experts ppo.gae_lambda=0.9
confirm experts_lambda0.95 ppo_experts ppo.gae_lambda=0.95
picks=$("$PY" benchmarks/learning_minatar.py --budget 327680 --best-screens 2 | grep -v '^\[')
echo "[minatar_confirm] the picks:"; echo "$picks"
n=0
while read -r method rest; do
  n=$((n + 1))
  # shellcheck disable=SC2086  # the overrides are words
  confirm "${n}_$method" "$method" $rest < /dev/null  # nothing in a run reads the picks
done <<< "$picks"
# each family's setting for the test seeds, by the rule written before these ran
# (docs/results/learning.md): needs the fixed reference (benchmarks/minatar_reference.py)
echo "[minatar_confirm] each family's choice:"
"$PY" benchmarks/learning_minatar.py --choose
