# BYOT with half the fine-tuning updates per phase (N_F = 5): twice the distillation rounds
# for the same budget.
algo: byot
finetune:
  updates: 5
