# BYOT, the second reading of "distillation steps 100, minibatches 64": 100 passes over
# the 64 minibatches (6,400 gradient steps).
algo: byot
distill:
  steps: null
  epochs: 100
