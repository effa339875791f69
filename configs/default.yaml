# `python -m byot_ray.main` with no arguments: BYOT on MinAtar-5 sized to finish in
# under 15 minutes on a 2-core laptop (local Ray, local MLflow store under ./mlruns).
base: minatar5.yaml
env_steps_per_game: 983040          # 12 iterations x 81,920 steps per game
eval:
  every_iterations: 3
  episodes: 32
  max_steps: 3000
