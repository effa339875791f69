"""The command that trains a single-game expert with RLlib's PPO (``byot_ray.rllib.expert``)::

    python -m byot_ray.rllib_expert --config configs/smoke.yaml --game breakout \\
        --iterations 10 --out experts/rllib [key=value ...]
"""

import sys

from byot_ray.rllib.expert import cli

if __name__ == "__main__":
    sys.exit(cli())
