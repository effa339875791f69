# PCGrad at learning rate 2e-3 (twice configs/minatar5.yaml's 1e-3): PCGrad's setting chosen
# on dev seeds 0-2 at 983,040 steps per game (benchmarks/learning_minatar.py --choose), for
# the test seeds.
algo: pcgrad
finetune:
  lr: 2.0e-3
