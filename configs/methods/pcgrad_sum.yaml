# PCGrad with the old gradient rule: the summed gradient's norm clipped, beside the default
# per-game clipping.
algo: pcgrad
finetune:
  multigame_clip: sum
