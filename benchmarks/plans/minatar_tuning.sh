#!/usr/bin/env bash
# The tuning plan of the MinAtar learning benchmark on the tuned PPO: every family gets
# the same kind of screens on dev seed 0 at 327,680 steps per game (4 iterations), then its
# best two are confirmed on dev seeds 0-2 at 983,040 steps (benchmarks/plans/minatar_confirm.sh). Each line trains only the units
# the cache lacks, writes its table to /tmp (never the committed JSON) and each finished unit
# to the committed snapshot, so the plan can be stopped anywhere and run again to go on:
#
#     bash benchmarks/plans/minatar_tuning.sh            # from the repository root
#
# Every screen here ran before GAE lambda 0.8 became configs/minatar5.yaml's default, so each
# line without a lambda of its own says the lambda of that time (0.95): the plan re-runs
# (or finds cached) exactly the units it trained.
#
# Then re-render the committed JSON and its ledger with --from-cache (docs/results/learning.md).
set -euo pipefail
cd "$(dirname "$0")/../.."
PY=${PY:-.venv/bin/python}
screen() {  # screen NAME METHODS... [-- OVERRIDES...]
  local name=$1; shift
  local methods=() sets=()
  while [[ $# -gt 0 && $1 != -- ]]; do methods+=("$1"); shift; done
  [[ $# -gt 0 ]] && shift && sets=("$@")
  # the screens ran on the PPO's earlier GAE lambda, 0.95, unless a line sets its own
  [[ " ${sets[*]:-} " == *" ppo.gae_lambda="* ]] || sets+=(ppo.gae_lambda=0.95)
  "$PY" benchmarks/learning_minatar.py --methods "${methods[@]}" --seeds 0 --budget 327680 --no-progress \
    --write-snapshot --out "/tmp/screen_$name.json" --plot "/tmp/screen_$name.png" \
    ${sets[@]:+--set "${sets[@]}"}
}
BASELINES=(multitask_ppo pcgrad)
# 1. every family's named settings on the tuned PPO (the gradient rule's _sum variants included)
screen defaults multitask_ppo pcgrad multitask_ppo_sum pcgrad_sum byot byot_stop_kl_keep_adam \
  byot_nd300_keep_adam byot_nd300 byot_keep_adam byot_nf5 byot_stop_kl
# 2. what the baselines' authors would tune: step size, entropy, the clipping norm, epochs
screen lr5e-4 "${BASELINES[@]}" -- finetune.lr=5e-4
screen lr2e-3 "${BASELINES[@]}" -- finetune.lr=2e-3
screen ent0.003 "${BASELINES[@]}" -- ppo.ent_coef=0.003
screen ent0.03 "${BASELINES[@]}" -- ppo.ent_coef=0.03
screen gradnorm2 "${BASELINES[@]}" -- finetune.max_grad_norm=2.0
screen epochs8 "${BASELINES[@]}" -- ppo.epochs=8
# 3. what the first screens pointed at, with equal counts: the baselines peaked at the grid's
#    top step size (lr 2e-3), so the grid goes one step further, and BYOT's own step sizes and
#    discount get screened; the baselines get as many more (discount, clip, and around the best
#    step size: less entropy, bigger minibatches, a shorter GAE horizon) so each family has 14
#    settings on dev seed 0. (finetune.updates is no setting of the baselines: it only cuts their
#    one continuous training into iterations, the evaluation and checkpoint cadence. Their
#    updates5 and updates20 units, run once, trained bit-identically; they count as one draw.)
screen lr4e-3 "${BASELINES[@]}" -- finetune.lr=4e-3
screen updates5 "${BASELINES[@]}" -- finetune.updates=5
screen gamma0.99 "${BASELINES[@]}" byot_stop_kl_keep_adam -- ppo.gamma=0.99
screen clip0.1 "${BASELINES[@]}" -- ppo.clip=0.1
screen lr2e-3_ent0.003 "${BASELINES[@]}" -- finetune.lr=2e-3 ppo.ent_coef=0.003
screen lr2e-3_mb4 "${BASELINES[@]}" -- finetune.lr=2e-3 ppo.minibatches=4
screen lr2e-3_lambda0.9 "${BASELINES[@]}" -- finetune.lr=2e-3 ppo.gae_lambda=0.9
BYOT_BEST=(byot_stop_kl_keep_adam byot_stop_kl)
screen byot_lr2e-3 "${BYOT_BEST[@]}" -- finetune.lr=2e-3
screen byot_lr5e-4 "${BYOT_BEST[@]}" -- finetune.lr=5e-4
screen byot_dlr1e-3 "${BYOT_BEST[@]}" -- distill.lr=1e-3
# the baselines' lr 2e-3 + GAE lambda 0.9 screen led both (PCGrad by far), so BYOT's best two
# get lambda 0.9 as well (the baselines had it at their best step size, BYOT at its own)
screen byot_lambda0.9 "${BYOT_BEST[@]}" -- ppo.gae_lambda=0.9
# 4. the single-game PPO: against published PPO (docs/ppo_minatar.md), the network of
#    gymnax-blines (its MLP in our layout) and sticky actions off in training and play; and
#    GAE lambda 0.9, which led the baselines' screens
screen ppo_mlp ppo_experts -- model.kind=minatar_mlp
screen ppo_lambda0.9 ppo_experts -- ppo.gae_lambda=0.9
screen ppo_no_sticky ppo_experts -- envs.minatar.sticky_action_prob=0.0 envs.minatar_eval_sticky_action_prob=0.0
# lambda 0.9 led the PPO's screen on every game and its 983,040-step seed 0 by far
# (benchmarks/plans/minatar_confirm.sh): lower values, before the default is chosen
screen ppo_lambda0.8 ppo_experts -- ppo.gae_lambda=0.8
screen ppo_lambda0.85 ppo_experts -- ppo.gae_lambda=0.85
# lambda 0.8 led 0.9 on that screen: 0.7 as well (and 0.6 where 0.7 leads); the best of the
# lower values is confirmed on dev seeds 0-2 (ppo_experts ppo.gae_lambda=<best>, 983,040 steps)
screen ppo_lambda0.7 ppo_experts -- ppo.gae_lambda=0.7
# If the PPO's default becomes lambda 0.8 (its confirmation on dev seeds 0-2 against 0.9's):
# each family's best screen once more with lambda 0.8 (docs/results/learning.md)
screen byot_lambda0.8 byot_stop_kl -- ppo.gae_lambda=0.8
screen lr2e-3_lambda0.8 "${BASELINES[@]}" -- finetune.lr=2e-3 ppo.gae_lambda=0.8
