# BYOT with 3x the paper's distillation steps (N_D = 300): the best N_D found on dev seeds
# with Table I's PPO (default.yaml keeps it).
algo: byot
distill:
  steps: 300
