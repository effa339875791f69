"""RLlib, an optional dependency, in one place: our network as an RLModule (``module``), any
RLModule checkpoint as a teacher (``teacher``: RLlib only, no cluster) and a single-game
expert trained by RLlib's PPO (``expert``: joins or starts Ray; ``python -m
byot_ray.rllib_expert``)."""
