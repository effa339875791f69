# Online BYOT on Atari-40: the paper's Table I (hyperparameters) and Table III (wrappers).
# Our reading where the paper is ambiguous (see docs/reading.md):
# * "Fine-tuning steps 100" = 100 PPO updates per fine-tuning phase (N_F). One update is a
#   rollout of 128 steps on each of 128 envs, so one iteration is 1,638,400 env steps per
#   game and the 2e8 budget is ~122 iterations. (Table I's "n-iterations 2e6" cannot be
#   reconciled with 2e8 steps; we count env steps explicitly instead.)
# * "PPO epochs" is garbled ("2.0 x 10 4"); we read 4 epochs x 4 minibatches.
# * "Distillation steps 100, minibatches 64": B (all games' final batches) is split into 64
#   game-balanced minibatches and N_D = 100 is read as 100 *gradient steps* cycling through
#   them (~1.6 passes over B), not 100 passes (distill.epochs: 100, 6,400 steps). Why: it
#   is the literal reading of "steps", and with N_F = 100 long phases (1.6M env steps) the
#   teachers move further per phase than on MinAtar, where N_D = 300 steps measured best
#   (docs/results/learning.md). Neither reading has been measured on Atari here (no
#   GPU); distill.stop_kl can end distillation by the KL left instead.
# * Teachers start every phase with a fresh Adam (the paper copies parameters only).
algo: byot
suite: atari40
seed: 0
env_steps_per_game: 200000000      # Table I "Training steps" (per game)
envs:
  num_envs: 128                     # Table III training
  eval_num_envs: 32                 # Table III evaluation
  atari_train:                      # Table III, training column
    max_episode_steps: 27000
    img_height: 84
    img_width: 84
    stack_num: 4
    gray_scale: true
    frame_skip: 4
    noop_max: 30
    episodic_life: true
    zero_discount_on_life_loss: false
    reward_clip: true
    repeat_action_probability: 0.0
    use_inter_area_resize: true
    use_fire_reset: true
    full_action_space: true
  atari_eval:                       # Table III, evaluation column
    max_episode_steps: 27000
    img_height: 84
    img_width: 84
    stack_num: 4
    gray_scale: true
    frame_skip: 4
    noop_max: 30
    episodic_life: false
    zero_discount_on_life_loss: false
    reward_clip: false
    repeat_action_probability: 0.0
    use_inter_area_resize: true
    use_fire_reset: true
    full_action_space: true
model:
  kind: nature_cnn                  # paper Fig. 6 left, ~4.88M parameters
  game_conditioning: false
  precision: fp32                   # the paper's; bf16: autocast in the learners (1.4x an iteration
                                    # on an AMX CPU, docs/results/throughput.md; learning checked on MinAtar, 1 seed)
  fused_adam: false                 # torch's default Adam; true: one fused kernel per step (faster,
                                    # other rounding; docs/results/throughput.md)
  compile: false                    # eager; true: torch.compile of the learners' updates (faster after a
                                    # one-off compile per process; needs a C++ compiler; other rounding)
ppo:
  horizon: 128
  epochs: 4
  minibatches: 4
  clip: 0.1
  ent_coef: 0.01
  vf_coef: 0.5
  gamma: 0.99
  gae_lambda: 0.95
  norm_adv: true
finetune:
  updates: 100                      # N_F
  lr: 2.5e-4
  max_grad_norm: 0.5
  buffer_rollouts: 1                # Table I "Fine-tuning steps used for buffer"
  keep_optimizer_state: false
distill:
  steps: 100                        # N_D, read as gradient steps (see the header)
  epochs: null                      # the other reading: passes over the 64 minibatches
  minibatches: 64
  stop_kl: null                     # no early stop
  temperature: 1.0                  # the paper's KL; < 1 sharpens the target (docs/reading.md)
  lr: 5.0e-4
  loader: arrow
eval:
  every_iterations: 5
  episodes: 256                     # Appendix B: 8 whole games on each of the 32 envs
  greedy: true
  overlap: true
checkpoint:
  every_iterations: 1
