# PCGrad: multi-task PPO with gradient surgery (per-game clipping).
algo: pcgrad
