# BYOT on MinAtar-5 (Young & Tian 2019): the CPU-scale suite for learning checks.
# Paper Table I values where they transfer; what differs from Atari-40, and why:
# * 64 envs per game (not 128) and N_F = 10 PPO updates per phase (not 100): MinAtar
#   games are learned within ~1-5M steps, so a phase of 1.6M steps (the Atari setting)
#   would leave only a handful of distillation rounds. One iteration here is
#   10 x 128 x 64 = 81,920 env steps per game.
# * MinAtar's standard sticky actions (0.1) in training and evaluation.
# * Observations: 10x10 grids padded to 10 channels; MinAtar's full 6-action set.
# * PPO tuned for MinAtar on dev seeds 0-2, not Atari's Table I (lr 2.5e-4, clip 0.1,
#   gamma 0.99, 4 minibatches): gymnax-blines' MinAtar PPO values (clip 0.2, gamma 0.999,
#   8 minibatches) with lr 1e-3, which learn every game faster here, and GAE lambda 0.8
#   (gymnax-blines: 0.95; MinAtar's AC baseline: 0.8), chosen after them (docs/ppo_minatar.md).
#   Every PPO learner uses them: BYOT's teachers, the experts and the baselines.
algo: byot
suite: minatar5
seed: 0
env_steps_per_game: 2000000
envs:
  num_envs: 64
  eval_num_envs: 16
  minatar:
    sticky_action_prob: 0.1
    difficulty_ramping: true
    max_episode_steps: 10000
    channels: 10
  minatar_eval_sticky_action_prob: 0.1
model:
  kind: minatar_cnn
ppo:
  horizon: 128
  epochs: 4
  minibatches: 8
  clip: 0.2
  ent_coef: 0.01
  vf_coef: 0.5
  gamma: 0.999
  gae_lambda: 0.8
finetune:
  updates: 10
  lr: 1.0e-3
  max_grad_norm: 0.5
  buffer_rollouts: 1
distill:
  steps: 100                        # the paper's N_D, read as gradient steps (default.yaml: 300)
  minibatches: 64
  lr: 5.0e-4
eval:
  every_iterations: 2
  episodes: 64                      # 4 whole games on each of the 16 envs
checkpoint:
  every_iterations: 1
