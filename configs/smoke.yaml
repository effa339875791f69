# A few hundred env steps per game end to end (used by the tests; < 3 minutes on 2 cores).
base: minatar5.yaml
env_steps_per_game: 512             # 2 iterations x (2 updates x 16 steps x 8 envs)
envs:
  num_envs: 8
  eval_num_envs: 4
  minatar:
    max_episode_steps: 24           # so even freeway ends episodes within the smoke budget
ppo:
  horizon: 16
finetune:
  updates: 2
distill:
  steps: 4
  minibatches: 4
eval:
  every_iterations: 1
  episodes: 4
mlflow:
  experiment: byot_ray_smoke
