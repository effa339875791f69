# BYOT as the paper sets it with bf16 autocast in the learners' forward and backward: does
# the faster arithmetic learn as well?
algo: byot
model:
  precision: bf16
