# Single-game PPO experts, one per game, at the same budget: the ENS reference of the
# learning benchmark.
algo: ppo_experts
