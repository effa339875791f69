# The paper's parameter-centroid ablation: BYOT with distillation replaced by averaging the
# teachers' weights.
algo: centroid
