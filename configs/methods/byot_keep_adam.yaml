# BYOT with each game's teacher keeping its Adam state across phases, beside the paper's
# fresh Adam per spawn (the option SPEC.md asks to measure).
algo: byot
finetune:
  keep_optimizer_state: true
