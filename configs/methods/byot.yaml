# BYOT as the paper sets it: the config's own distill and finetune keys (minatar5: N_D = 100
# gradient steps, the first reading of "distillation steps 100, minibatches 64").
algo: byot
