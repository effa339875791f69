# Multi-task PPO with the old gradient rule: the summed gradient's norm clipped, beside the
# default per-game clipping.
algo: multitask_ppo
finetune:
  multigame_clip: sum
