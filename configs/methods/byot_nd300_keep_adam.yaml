# byot_keep_adam on the best N_D: do teachers that fall behind the experts
# (training_vs_experts) lose their progress with the fresh Adam of every spawn?
algo: byot
distill:
  steps: 300
finetune:
  keep_optimizer_state: true
