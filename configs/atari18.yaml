# Atari-18 ablations (paper Appendix C): Atari-40 settings with Table V's changes.
base: atari40.yaml
suite: atari18
env_steps_per_game: 50000000        # Table V: 5e7
envs:
  num_envs: 64                      # Table V (training); evaluation stays 32
ppo:
  horizon: 64                       # Table V
# distill: N_D = 100 gradient steps, as atari40.yaml (its header says why that reading).
