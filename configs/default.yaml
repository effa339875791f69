# `python -m byot_ray.main` with no arguments (`make run`): BYOT on MinAtar-5 sized for a
# 2-core laptop (local Ray, local MLflow store under ./mlruns). Its measured time, machine
# and scores: docs/results/default-run.md (benchmarks/results/default_run.json).
base: minatar5.yaml
env_steps_per_game: 491520          # 6 iterations x 81,920 steps per game: within 15 min on 2 cores (12 took 25 min with the tuned PPO)
distill:
  # N_D = 300, not minatar5's (the paper's) 100: with N_F = 10 short phases, 100 steps left
  # 5x more KL after distillation and a third less score; distilling to a KL bound (steps
  # 1000, stop_kl 0.0005) scored higher still but costs ~25-30 s more per iteration on 2
  # cores. Both measured on dev seeds with Atari's Table I PPO, before minatar5's PPO was
  # tuned (docs/results/learning.md, the ledger of benchmarks/results/learning_minatar.json).
  steps: 300
finetune:
  # Each teacher keeps its Adam state across spawns, not the paper's fresh Adam (minatar5
  # keeps the paper's): with a fresh Adam the teachers trained behind the single-game experts
  # on asterix and space_invaders while the student stayed within KL 0.001 of them. Measured
  # the same way (docs/results/learning.md).
  keep_optimizer_state: true
eval:
  every_iterations: 3
  episodes: 32
