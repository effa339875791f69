# byot_nd300 with bf16 autocast in the learners' forward and backward.
algo: byot
distill:
  steps: 300
model:
  precision: bf16
