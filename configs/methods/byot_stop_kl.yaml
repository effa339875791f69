# BYOT distilling until the KL to every teacher is below 0.002 (at most 1,000 steps).
algo: byot
distill:
  steps: 1000
  stop_kl: 0.002
