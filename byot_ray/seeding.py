"""Where every environment's seed comes from, in ranges that never overlap.

EnvPool and ``MinAtarVecEnv`` seed env ``j`` of a vector env with ``seed + j``, so a vector
env occupies the range ``[seed, seed + num_envs)``. The ranges below are disjoint by
construction (``tests/test_evaluation.py`` checks it):

* training (teachers, collectors, experts) of game ``i`` in run seed ``s``:
  ``[1000 s + i, 1000 s + i + num_envs)``: for one game, different run seeds never meet
  (``num_envs <= 1000 - MAX_GAMES``), and all of it lies below ``EVAL_BASE``;
* evaluation of game ``i`` in run seed ``s``: ``EVAL_BASE + (s * MAX_GAMES + i) * MAX_ENVS``
  plus ``[0, eval_num_envs)``: apart from training, from every other game and from every
  other run seed.

The limits (``MAX_SEED``, ``MAX_GAMES``, ``MAX_ENVS``) keep every seed below 2**31, the
largest EnvPool accepts; ``config.validate`` refuses a config outside them.
"""

from __future__ import annotations

TRAIN_STRIDE = 1000  # seeds per run seed in the training range
MAX_GAMES = 128
MAX_ENVS = 1024  # evaluation envs per game
MAX_TRAIN_ENVS = TRAIN_STRIDE - MAX_GAMES  # training envs per game
EVAL_BASE = 1 << 30
MAX_SEED = (1 << 30) // (MAX_GAMES * MAX_ENVS) - 1  # 8191


def train_seed(run_seed: int, game_index: int) -> int:
    """Seed of game ``game_index``'s training vector env (its env ``j`` gets ``+ j``)."""
    return run_seed * TRAIN_STRIDE + game_index


def eval_seed(run_seed: int, game_index: int) -> int:
    """Seed of game ``game_index``'s evaluation vector env (its env ``j`` gets ``+ j``)."""
    return EVAL_BASE + (run_seed * MAX_GAMES + game_index) * MAX_ENVS
