"""byot_ray.envs against real MinAtar and EnvPool environments (no mocks; a few hundred
steps each). The EnvPool tests also pin down the EnvPool behaviour base.py documents."""

from dataclasses import asdict, replace

import envpool
import numpy as np
import pytest

from byot_ray.config import AtariSettings, MinAtarSettings
from byot_ray.envs import (SUITES, EnvSpec, UnknownGameError, VecEnv, env_spec, game_kind,
                           make_vec_env, resolve_games)
from byot_ray.envs.suites import MINATAR_GAMES, atari_games

GAME_CHANNELS = {"asterix": 4, "breakout": 4, "freeway": 7, "seaquest": 10, "space_invaders": 6}


def rollout(env: VecEnv, steps: int, seed: int = 0, reset_action: int | None = None):
    """Random actions; on autoreset steps send ``reset_action`` when given."""
    rng = np.random.default_rng(seed)
    out = [env.reset()]
    rews, terms, truncs = [], [], []
    done = np.zeros(env.num_envs, bool)
    for _ in range(steps):
        a = rng.integers(0, env.spec.num_actions, env.num_envs)
        if reset_action is not None:
            a[done] = reset_action
        o, r, te, tr = env.step(a)
        out.append(o), rews.append(r), terms.append(te), truncs.append(tr)
        done = te | tr
    return np.stack(out), np.stack(rews), np.stack(terms), np.stack(truncs)


def raw_envpool(game, n, settings, seed):
    return envpool.make(f"{game}-v5", env_type="gymnasium", num_envs=n, seed=seed,
                        num_threads=1, **asdict(settings))


# --------------------------------------------------------------------------- suites


def test_suites_and_names():
    assert {k: len(v) for k, v in SUITES.items()} == {"atari40": 40, "atari18": 18, "minatar5": 5}
    assert "Riverraid" in SUITES["atari40"]
    assert resolve_games("minatar5") == list(MINATAR_GAMES)
    assert resolve_games("atari18") == SUITES["atari18"]
    assert resolve_games("minatar5", ["Pong", "Breakout"]) == ["Pong", "Breakout"]
    names = atari_games()
    assert {"Breakout", "MontezumaRevenge", "Pong"} <= set(names) and len(names) > 50
    assert not any(n.startswith(("CartPole", "Ant", "Humanoid")) for n in names)
    assert game_kind("Breakout") == "atari" and game_kind("breakout") == "minatar"


def test_unknown_names_list_closest():
    with pytest.raises(UnknownGameError, match=r"unknown game 'Breakuot'; closest: Breakout"):
        resolve_games("atari40", ["Pong", "Breakuot"])
    with pytest.raises(UnknownGameError, match=r"'atari41'.*closest: atari40"):
        resolve_games("atari41")
    with pytest.raises(UnknownGameError, match="space_invaders"):
        game_kind("space_invader")
    with pytest.raises(ValueError, match="mix.*Pong.*breakout"):
        resolve_games("x", ["Pong", "breakout"])
    with pytest.raises(ValueError, match="more than once"):
        resolve_games("x", ["Pong", "Pong"])


def test_settings_of_the_wrong_kind():
    with pytest.raises(TypeError, match="AtariSettings"):
        make_vec_env("Pong", 1, MinAtarSettings())
    with pytest.raises(TypeError, match="MinAtarSettings"):
        env_spec("freeway", AtariSettings())


# --------------------------------------------------------------------------- MinAtar


@pytest.mark.parametrize("game", MINATAR_GAMES)
def test_minatar_shapes_and_padding(game):
    spec = env_spec(game, MinAtarSettings())
    assert spec == EnvSpec(game, "minatar", (10, 10, 10), 6, 1, 10)
    env = make_vec_env(game, 3, MinAtarSettings(), seed=1)
    obs, rew, term, trunc = rollout(env, 60)
    assert obs.shape == (61, 3, 10, 10, 10) and obs.dtype == np.uint8
    assert rew.dtype == np.float32 and term.dtype == trunc.dtype == np.bool_
    assert set(np.unique(obs)) <= {0, 1}
    c = GAME_CHANNELS[game]
    assert obs[:, :, :c].any() and not obs[:, :, c:].any()  # zero padding after the game's own


def test_minatar_channel_limit():
    with pytest.raises(ValueError, match="10 channels"):
        make_vec_env("seaquest", 1, MinAtarSettings(channels=6))


def test_minatar_autoreset_and_episodes():
    settings = MinAtarSettings(sticky_action_prob=0.0)
    env = make_vec_env("breakout", 4, settings, seed=0)  # random play loses a ball quickly
    obs, rew, term, trunc = rollout(env, 300)
    done = term | trunc
    assert term.sum() > 8 and not trunc.any()
    after = np.roll(done, 1, axis=0)
    after[0] = False
    assert (rew[after] == 0).all() and not (term | trunc)[after].any()
    # the step after a done step is a fresh episode: MinAtar breakout starts with 30 bricks
    t, i = np.argwhere(after)[0]
    assert obs[t + 1, i, 3].sum() == 30
    # the action sent on the autoreset step is ignored
    other = make_vec_env("breakout", 4, settings, seed=0)
    env2 = make_vec_env("breakout", 4, settings, seed=0)
    a, *_ = rollout(env2, 300, reset_action=0)
    b, *_ = rollout(other, 300, reset_action=5)
    assert (a == b).all()
    # whole episodes: returns = reward sums, lengths = applied actions
    eps = env.pop_episodes()
    assert len(eps) == done.sum() and env.pop_episodes() == []
    for i in range(4):
        ends = np.flatnonzero(done[:, i])
        starts = np.concatenate([[0], ends[:-1] + 2])  # the autoreset step is not counted
        want = [(float(rew[s:e + 1, i].sum()), int(e - s + 1)) for s, e in zip(starts, ends)]
        for w in want:  # eps interleaves envs in time order: match as a multiset
            assert w in eps
            eps.remove(w)
    assert eps == []


def test_minatar_truncation():
    env = make_vec_env("freeway", 2, MinAtarSettings(max_episode_steps=7), seed=0)
    obs, rew, term, trunc = rollout(env, 24)
    assert not term.any()
    assert (np.flatnonzero(trunc[:, 0]) == [6, 14, 22]).all()  # 7 actions, 1 autoreset step
    assert sorted(length for _, length in env.pop_episodes()) == [7] * 6


def test_minatar_determinism_and_ownership():
    a = rollout(make_vec_env("seaquest", 2, MinAtarSettings(), seed=3), 200)
    b = rollout(make_vec_env("seaquest", 2, MinAtarSettings(), seed=3), 200)
    c = rollout(make_vec_env("seaquest", 2, MinAtarSettings(), seed=4), 200)
    assert all((x == y).all() for x, y in zip(a, b))
    assert not (a[0] == c[0]).all()
    env = make_vec_env("asterix", 2, MinAtarSettings())
    first = env.reset()
    kept = first.copy()
    for _ in range(20):
        env.step(np.zeros(2, int))
    assert (first == kept).all()


# --------------------------------------------------------------------------- EnvPool Atari


@pytest.mark.parametrize("game", MINATAR_GAMES)
def test_minatar_games_play_exactly_as_minatar_environment_does(game):
    """Our game loop (the game's module alone, no renderer) against ``minatar.Environment``,
    step for step over 6,000 steps with episodes ending and restarting: the same frames,
    rewards and ends, with sticky actions and difficulty ramping on."""
    import minatar

    from byot_ray.envs.minatar import StickyGame

    for seed in (0, 7):
        theirs = minatar.Environment(game, sticky_action_prob=0.1, difficulty_ramping=True)
        theirs.seed(seed)
        ours = StickyGame(game, 0.1, True, seed)
        theirs.reset(), ours.reset()
        actions = np.random.default_rng(seed).integers(0, 6, 6000)
        ends = 0
        for a in actions.tolist():
            assert ours.act(a) == theirs.act(a)
            assert np.array_equal(ours.state(), theirs.state())
            if theirs.env.terminal:
                ends += 1
                theirs.reset(), ours.reset()
                assert np.array_equal(ours.state(), theirs.state())
        assert ends >= 2, ends


@pytest.mark.subprocess
def test_playing_minatar_imports_no_renderer():
    """``import minatar`` imports matplotlib and seaborn (~1.5 s per process); a process
    that plays a game through byot_ray never does."""
    import subprocess
    import sys

    code = ("import sys; from byot_ray.config import MinAtarSettings; from byot_ray.envs import make_vec_env\n"
            "env = make_vec_env('seaquest', 2, MinAtarSettings(), seed=0); env.reset(); env.step([1, 2])\n"
            "print(sorted(m for m in ('minatar', 'matplotlib', 'seaborn', 'scipy', 'pandas') if m in sys.modules))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]", r.stdout


def test_atari_shapes_frame_order_and_ownership():
    settings = AtariSettings()
    spec = env_spec("Breakout", settings)
    assert spec == EnvSpec("Breakout", "atari", (4, 84, 84), 18, 4, 1)
    env = make_vec_env("Breakout", 2, settings, seed=0)
    obs, rew, term, trunc = rollout(env, 40)
    assert env.spec == spec
    assert obs.shape == (41, 2, 4, 84, 84) and obs.dtype == np.uint8
    assert rew.dtype == np.float32 and term.dtype == trunc.dtype == np.bool_
    # oldest frame first: each step pushes one new frame at the end. 40 steps cannot end a
    # 5-life game, and a life loss (seen here) does not reset the stack.
    assert term.any() and not trunc.any()
    assert (obs[1:, :, :-1] == obs[:-1, :, 1:]).all()
    assert not (obs[1:, :, -1] == obs[:-1, :, -1]).all()
    first = obs[1].copy()
    kept = obs[1]
    env.step(np.zeros(2, int))
    assert (first == kept).all()
    env.close()
    rgb = env_spec("Breakout", replace(settings, gray_scale=False, full_action_space=False))
    assert (rgb.obs_shape, rgb.num_actions, rgb.channels_per_frame) == ((12, 84, 84), 4, 3)


def test_atari_truncation_autoreset():
    settings = replace(AtariSettings(), max_episode_steps=20)
    a = rollout(make_vec_env("Pong", 2, settings, seed=0), 45, reset_action=0)
    env = make_vec_env("Pong", 2, settings, seed=0)
    obs, rew, term, trunc = rollout(env, 45, reset_action=3)
    assert (a[0] == obs).all()  # the reset-step action is ignored
    assert (np.flatnonzero(trunc[:, 0]) == [19, 40]).all() and not term.any()
    t = 20  # the step after truncation: a fresh game, every stacked frame identical
    assert not trunc[t].any() and (rew[t] == 0).all()
    assert (obs[t + 1] == obs[t + 1][:, :1]).all()
    eps = env.pop_episodes()
    assert [n for _, n in eps] == [20] * 4


def compare_with_envpool(game, settings, steps, seed=0, n=2):
    """Step our env and raw EnvPool with the same actions; whole games from raw info."""
    ours = make_vec_env(game, n, settings, seed=seed)
    raw = raw_envpool(game, n, settings, seed)
    rng = np.random.default_rng(seed)
    o1, (o2, _) = ours.reset(), raw.reset()
    assert (o1 == o2).all()
    ret, clipped, games, life_losses = np.zeros(n), np.zeros(n), [], np.zeros(n, int)
    steps_log = []
    for _ in range(steps):
        a = rng.integers(0, 18, n)
        o1, r1, te1, tr1 = ours.step(a)
        o2, r2, te2, tr2, info = raw.step(a.astype(np.int32))
        assert (o1 == o2).all() and (r1 == r2).all() and (te1 == te2).all() and (tr1 == tr2).all()
        ret += info["reward"]
        clipped += r2
        life_losses += te2 & (info["terminated"] == 0)
        steps_log.append((te2.copy(), info["terminated"].copy(), info["lives"].copy()))
        for i in np.flatnonzero(info["terminated"].astype(bool) | tr2):
            games.append((float(ret[i]), int(info["elapsed_step"][i]), float(clipped[i])))
            ret[i] = clipped[i] = 0
    return ours.pop_episodes(), games, life_losses, steps_log


def test_atari_episodic_life_whole_game_episodes():
    """Breakout, random play: 5 lives, each loss a training episode; one recorded game."""
    settings = AtariSettings()  # episodic_life=True, reward_clip=True
    eps, games, life_losses, log = compare_with_envpool("Breakout", settings, 420)
    assert len(games) >= 2 and life_losses.sum() >= 4 * len(games)
    assert sorted((r, n) for r, n, _ in games) == sorted(eps)
    # after a life loss the game continues: same lives, elapsed_step, frame stack shifts
    env = make_vec_env("Breakout", 1, settings, seed=0)
    raw = raw_envpool("Breakout", 1, settings, 0)
    env.reset(), raw.reset()
    rng = np.random.default_rng(1)
    prev, seen = None, 0
    for _ in range(300):
        a = rng.integers(0, 18, 1)
        o, r, te, tr = env.step(a)
        o2, _, te2, _, info = raw.step(a.astype(np.int32))
        if prev is not None and prev[0][0] and not prev[1]["terminated"][0]:  # after life loss
            seen += 1
            assert r[0] == 0 and not te[0] and not tr[0]
            assert info["lives"][0] == prev[1]["lives"][0] > 0
            assert info["elapsed_step"][0] == prev[1]["elapsed_step"][0]
            assert (o[0, :-1] == prev[2][0, 1:]).all()  # not a reset: the stack goes on
        prev = (te2.copy(), {k: v.copy() for k, v in info.items() if k != "players"}, o)
    assert seen >= 4


def test_atari_episode_returns_are_unclipped():
    settings = replace(AtariSettings(), max_episode_steps=150)
    eps, games, _, _ = compare_with_envpool("SpaceInvaders", settings, 305)
    assert len(eps) == 4 and sorted(eps) == sorted((r, n) for r, n, _ in games)
    assert all(n == 150 for _, n in eps)
    assert any(r > c for r, _, c in games)  # SpaceInvaders scores 5..30 a hit; clipped: 1


def test_atari_life_loss_reset_step_ignores_action():
    settings = AtariSettings()
    a = rollout(make_vec_env("Breakout", 1, settings, seed=5), 250, reset_action=0)
    b = rollout(make_vec_env("Breakout", 1, settings, seed=5), 250, reset_action=3)
    assert a[2].sum() >= 4  # several life losses / game overs happened
    assert all((x == y).all() for x, y in zip(a, b))
    c = rollout(make_vec_env("Breakout", 1, settings, seed=5), 250, seed=1)  # control
    assert not (a[0] == c[0]).all()


def test_atari_determinism():
    settings = AtariSettings()
    a = rollout(make_vec_env("Pong", 2, settings, seed=7), 50)
    b = rollout(make_vec_env("Pong", 2, settings, seed=7), 50)
    assert all((x == y).all() for x, y in zip(a, b))
