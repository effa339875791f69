# Multi-task PPO: one network, one summed PPO update over every game (per-game clipping).
algo: multitask_ppo
