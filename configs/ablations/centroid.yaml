# The paper's Appendix G: the multi-game network set to the centroid of the teachers' parameters
# instead of distilled from their policies (so no distillation setting applies). The paper:
# 8.0% IQM HNS against BYOT's 105.9%.
algo: centroid
distill:
  stop_kl: null
