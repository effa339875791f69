# `python -m byot_ray.main` with no arguments (`make run`): BYOT on MinAtar-5 sized for a
# 2-core laptop (local Ray, local MLflow store under ./mlruns). Its measured time, machine
# and scores: docs/results/default-run.md (benchmarks/results/default_run.json).
base: minatar5.yaml
env_steps_per_game: 983040          # 12 iterations x 81,920 steps per game
distill:
  # N_D = 300, not minatar5's (the paper's) 100: with N_F = 10 short phases, 100 steps left
  # 5x more KL after distillation and cost a third of the score. Measured, 3 seeds at
  # 327,680 steps/game (benchmarks/results/learning_minatar_327k_old_protocol.json, dev seeds
  # 0-2, the earlier evaluation protocol): IQM ENS 88.0% with 300
  # vs 55.5% with 100; KL left after distillation 0.0014 vs 0.0075.
  # Stronger still, at 1M steps/game (3 seeds, 256 games, Adam kept as below): steps 1000
  # with stop_kl 0.0005 (stop once the KL to every teacher is below it), IQM ENS 111.1% vs
  # 99.0% with 300 (benchmarks/results/learning_minatar.json, dev seeds 0-2); it costs ~25-30 s
  # more distillation per iteration on 2 cores, so 300 stays the default here to keep the
  # run short.
  steps: 300
finetune:
  # Each teacher keeps its Adam state across spawns, not the paper's fresh Adam (minatar5
  # keeps the paper's). With a fresh Adam the teachers trained behind the single-game
  # experts on asterix and space_invaders (64% and 71% of the experts' training return),
  # while the student was within KL 0.001 of them. Measured, 3 seeds at 983,040 steps/game
  # (benchmarks/results/learning_minatar.json, dev seeds, 256 games per game): IQM ENS 99.0% kept vs
  # 89.2% fresh, mean 106.8% vs 90.6%; teachers at 93% / 89% of the experts there.
  keep_optimizer_state: true
eval:
  every_iterations: 3
  episodes: 32
