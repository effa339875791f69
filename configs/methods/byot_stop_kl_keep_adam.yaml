# The best setting distilled harder: up to 1,000 steps until the KL to every teacher is below
# 0.0005, teachers keeping their Adam state (does the student's greedy play lose what the
# teachers learned to near-ties of the argmax? distill/agree/<game> says how often their
# argmaxes agree).
algo: byot
distill:
  steps: 1000
  stop_kl: 0.0005
finetune:
  keep_optimizer_state: true
