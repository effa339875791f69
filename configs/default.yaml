# `python -m byot_ray.main` with no arguments: BYOT on MinAtar-5 sized to finish in
# under 15 minutes on a 2-core laptop (local Ray, local MLflow store under ./mlruns).
base: minatar5.yaml
env_steps_per_game: 983040          # 12 iterations x 81,920 steps per game
distill:
  # N_D = 300, not minatar5's (the paper's) 100: with N_F = 10 short phases, 100 steps left
  # 5x more KL after distillation and cost a third of the score. Measured, 3 seeds at
  # 327,680 steps/game (benchmarks/results/learning_minatar.json): IQM ENS 88.0% with 300
  # vs 55.5% with 100; KL left after distillation 0.0014 vs 0.0075.
  steps: 300
eval:
  every_iterations: 3
  episodes: 32
