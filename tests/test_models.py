"""byot_ray.learning.models (+ byot_ray.model_report): shapes, parameter counts vs the paper, conditioning, input checks."""

from __future__ import annotations

import math

import pytest
import torch

from byot_ray.learning.models import (KINDS, PAPER_PARAMS, ActorCritic, build_model, count_parameters,
                                      resolve_kind)
from byot_ray.model_report import format_table, parameter_table

torch.set_num_threads(1)

ATARI = ((4, 84, 84), 18)
MINATAR = ((10, 10, 10), 6)
INPUT_FOR = {"nature_cnn": ATARI, "resnet": ATARI, "shared_decoder": ATARI,
             "minatar_cnn": MINATAR, "minatar_mlp": MINATAR, "minatar_resnet": MINATAR,
             "minatar_shared_decoder": MINATAR}

# Our exact counts (docs/models.md explains the layouts).
OURS_ATARI = {"nature_cnn": 4_874_931, "resnet": 10_551_315, "shared_decoder": 4_087_475}


def _obs(shape, batch=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    hi = 256 if shape[1] > 30 else 2
    return torch.randint(0, hi, (batch, *shape), generator=g, dtype=torch.uint8)


@pytest.fixture(scope="module")
def models():
    torch.manual_seed(0)
    return {k: build_model(k, *INPUT_FOR[k]) for k in KINDS}


@pytest.mark.parametrize("kind", KINDS)
def test_output_shapes_and_dtypes(models, kind):
    m = models[kind]
    shape, actions = INPUT_FOR[kind]
    with torch.no_grad():
        logits, value = m(_obs(shape, batch=5))
    assert logits.shape == (5, actions) and logits.dtype == torch.float32
    assert value.shape == (5,) and value.dtype == torch.float32
    assert torch.isfinite(logits).all() and torch.isfinite(value).all()
    assert (m.kind, m.obs_shape, m.num_actions, m.num_games, m.game_conditioning) == (
        kind, shape, actions, 1, False)


@pytest.mark.parametrize("kind", sorted(PAPER_PARAMS))
def test_atari_parameter_counts_vs_paper(models, kind):
    n = count_parameters(models[kind])
    assert n == OURS_ATARI[kind]
    assert abs(n - PAPER_PARAMS[kind]) / PAPER_PARAMS[kind] < 0.05


def test_shared_decoder_count_is_exact_and_main_within_2048():
    assert OURS_ATARI["shared_decoder"] == PAPER_PARAMS["shared_decoder"]
    assert PAPER_PARAMS["nature_cnn"] - OURS_ATARI["nature_cnn"] == 2048


def test_game_conditioning_param_count():
    base = count_parameters(build_model("nature_cnn", *ATARI))
    cond = count_parameters(build_model("nature_cnn", *ATARI, num_games=40,
                                        game_conditioning=True))
    assert cond - base == 40 * 1024  # one-hot of 40 games into the 3136 -> 1024 torso layer


def test_auto_kind():
    assert resolve_kind("auto", (4, 84, 84)) == "nature_cnn"
    assert resolve_kind("auto", (10, 10, 10)) == "minatar_cnn"
    assert build_model("auto", *MINATAR).kind == "minatar_cnn"
    with pytest.raises(ValueError, match="auto"):
        resolve_kind("auto", (3, 33, 33))


def test_unknown_kind_lists_valid_kinds():
    with pytest.raises(ValueError, match="nature_cnn.*resnet.*shared_decoder.*minatar_cnn"):
        build_model("transformer", *ATARI)


def test_kind_rejects_input_it_cannot_take():
    with pytest.raises(ValueError, match=r"nature_cnn.*\(10, 10, 10\).*>= 36"):
        build_model("nature_cnn", *MINATAR)
    with pytest.raises(ValueError, match=r"shared_decoder.*\(10, 10, 10\)"):
        build_model("shared_decoder", *MINATAR)
    with pytest.raises(ValueError, match=r"minatar_cnn.*\(4, 84, 84\)"):
        build_model("minatar_cnn", *ATARI)
    for kind in ("minatar_resnet", "minatar_shared_decoder"):
        with pytest.raises(ValueError, match=kind + r".*\(4, 84, 84\).*<= 32"):
            build_model(kind, *ATARI)
    with pytest.raises(ValueError, match="obs_shape"):
        build_model("nature_cnn", (84, 84), 18)


@pytest.mark.parametrize("kind", ["nature_cnn", "shared_decoder", "minatar_cnn"])
def test_game_conditioning(kind):
    torch.manual_seed(1)
    shape, actions = INPUT_FOR[kind]
    m = build_model(kind, shape, actions, num_games=4, game_conditioning=True)
    # Bigger weights on the one-hot inputs so the effect is not lost in the 0.01 head gain.
    with torch.no_grad():
        m.torso[0].weight[:, -4:].normal_(0, 1.0)
    obs = _obs(shape, batch=1).expand(2, *shape).contiguous()  # the same frame twice
    with torch.no_grad():
        lg, v = m(obs, torch.tensor([0, 3]))
        lg2, v2 = m(obs, torch.tensor([0, 0]))
    assert not torch.allclose(lg[0], lg[1]) and not torch.allclose(v[0], v[1])
    assert torch.allclose(lg2[0], lg2[1]) and torch.allclose(v2[0], v2[1])
    with pytest.raises(ValueError, match="game_ids"):
        m(obs)
    with pytest.raises(ValueError, match="out of range"):
        m(obs, torch.tensor([0, 4]))
    with pytest.raises(ValueError, match="out of range"):
        m(obs, torch.tensor([-1, 0]))
    with pytest.raises(ValueError, match="shape"):
        m(obs, torch.tensor([0, 1, 2]))


def test_resnet_game_conditioning_shapes():
    m = build_model("resnet", *MINATAR, num_games=3, game_conditioning=True)
    with torch.no_grad():
        lg, v = m(_obs(MINATAR[0], batch=2), torch.tensor([2, 1]))
    assert lg.shape == (2, 6) and v.shape == (2,)


def test_unconditioned_model_ignores_game_ids(models):
    m = models["minatar_cnn"]
    obs = _obs(MINATAR[0], batch=2)
    with torch.no_grad():
        a = m(obs)
        b = m(obs, torch.tensor([5, 7]))
    assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1])


@pytest.mark.parametrize("bad", [(2, 4, 84, 83), (2, 3, 84, 84), (4, 84, 84), (2, 84, 84, 4)])
def test_bad_obs_shape_raises_naming_shapes(models, bad):
    with pytest.raises(ValueError) as e:
        models["nature_cnn"](torch.zeros(bad, dtype=torch.uint8))
    assert "[B, 4, 84, 84]" in str(e.value) and str(tuple(bad)) in str(e.value)


@pytest.mark.parametrize("kind", ["nature_cnn", "resnet", "shared_decoder"])
def test_uint8_input_is_scaled(models, kind):
    m = models[kind]
    x = _obs(ATARI[0], batch=2, seed=3)
    with torch.no_grad():
        lu, vu = m(x)
        lf, vf = m(x.float() / 255.0)
    assert torch.allclose(lu, lf, atol=1e-6) and torch.allclose(vu, vf, atol=1e-6)


def test_minatar_uint8_and_bool_not_rescaled(models):
    m = models["minatar_cnn"]
    x = _obs(MINATAR[0], batch=2)
    with torch.no_grad():
        a, b, c = m(x), m(x.float()), m(x.bool())
    assert torch.allclose(a[0], b[0]) and torch.allclose(a[0], c[0])


@pytest.mark.parametrize("kind", KINDS)
def test_gradients_reach_every_parameter(kind):
    torch.manual_seed(2)
    shape, actions = INPUT_FOR[kind]
    if kind == "resnet":
        shape = (4, 84, 84)
    m = build_model(kind, shape, actions, num_games=3, game_conditioning=True)
    lg, v = m(_obs(shape, batch=4), torch.tensor([0, 1, 2, 1]))
    (lg.logsumexp(-1).sum() + v.pow(2).sum()).backward()
    for name, p in m.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name


def test_init_like_cleanrl(models):
    m = models["nature_cnn"]
    for mod in m.modules():
        if isinstance(mod, (torch.nn.Linear, torch.nn.Conv2d)):
            assert torch.count_nonzero(mod.bias) == 0
    w = m.policy_head.weight  # orthogonal rows scaled by 0.01
    assert torch.allclose(w @ w.T, 1e-4 * torch.eye(18), atol=1e-6)
    wv = m.value_head.weight
    assert torch.allclose(wv.norm(), torch.tensor(1.0), atol=1e-5)


def test_shared_decoder_really_shares():
    m = build_model("shared_decoder", *ATARI)
    assert hasattr(m, "decoder") and not hasattr(m, "policy_decoder")
    n = build_model("nature_cnn", *ATARI)
    assert count_parameters(n) - count_parameters(m) == count_parameters(n.value_decoder)


def test_spec_rebuilds_same_architecture(models):
    m = models["minatar_cnn"]
    clone = build_model(**m.spec)
    clone.load_state_dict(m.state_dict())
    obs = _obs(MINATAR[0])
    with torch.no_grad():
        assert torch.equal(m(obs)[0], clone(obs)[0])


def test_parameter_table():
    rows = parameter_table(num_games=40)
    got = {(r["kind"], r["game_conditioning"], r["input"]): r for r in rows}
    assert ("nature_cnn", False, "minatar") not in got  # variants skip inputs they reject
    assert got[("shared_decoder", False, "atari")]["diff_pct"] == 0.0
    assert got[("minatar_cnn", False, "minatar")]["paper"] is None
    text = format_table(rows)
    assert "4,087,475" in text and "4,876,979" in text


def test_actorcritic_direct_construction():
    m = ActorCritic("minatar_cnn", (4, 10, 10), 3)
    assert m.obs_shape == (4, 10, 10) and m.obs_scale == 1.0
    with pytest.raises(ValueError, match="num_actions"):
        ActorCritic("minatar_cnn", (4, 10, 10), 0)


def test_minatar_mlp_known_layout():
    """minatar_mlp: the flattened 10x10x10 grid -> 256 (shared) -> 256 per head -> heads, no
    convolution: 1000*256+256 + 2*(256*256+256) + (256*6+6) + (256+1) parameters."""
    m = build_model("minatar_mlp", *MINATAR)
    assert count_parameters(m) == 1000 * 256 + 256 + 2 * (256 * 256 + 256) + 256 * 6 + 6 + 257 == 389_639
    assert not any(isinstance(x, torch.nn.Conv2d) for x in m.modules())
    logits, value = m(_obs(MINATAR[0]))
    assert logits.shape == (3, 6) and value.shape == (3,)
    with pytest.raises(ValueError, match="minatar_mlp"):
        build_model("minatar_mlp", *ATARI)


# ------------------------------------------------ the MinAtar ablation kinds, conditioning on every kind
#
# Known answers are computed here from the layer sizes, not read from the code.

def _conv(c_in, c_out, k):
    return c_in * c_out * k * k + c_out


def _linear(d_in, d_out):
    return d_in * d_out + d_out


def _impala_out(size):  # conv 3x3 pad 1 keeps the size; max-pool 3x3/2 pad 1 halves it (ceil)
    return (size + 2 - 3) // 2 + 1


def _expected_params(kind, shape, actions, games=0):
    """Parameter count of ``kind`` on ``shape``/``actions`` from its layer sizes; ``games`` is
    the one-hot width on the torso's input (0: no conditioning)."""
    c, h, w = shape
    if kind in ("nature_cnn", "shared_decoder"):
        enc = _conv(c, 32, 8) + _conv(32, 64, 4) + _conv(64, 64, 3)
        oh, ow = (((h - 8) // 4 + 1 - 4) // 2 + 1) - 2, (((w - 8) // 4 + 1 - 4) // 2 + 1) - 2
        feat, torso, stack = 64 * oh * ow, 1024, (512, 512)
    elif kind == "resnet":
        enc, c_in, oh, ow = 0, c, h, w
        for c_out in (64, 128, 64):
            enc += _conv(c_in, c_out, 3) + 2 * 2 * _conv(c_out, c_out, 3)
            c_in, oh, ow = c_out, _impala_out(oh), _impala_out(ow)
        feat, torso, stack = 64 * oh * ow, 1024, (512, 512)
    elif kind in ("minatar_cnn", "minatar_shared_decoder"):
        enc, feat, torso, stack = _conv(c, 16, 3), 16 * (h - 2) * (w - 2), 256, (128,)
    elif kind == "minatar_resnet":  # padded conv + 2 residual blocks of two 16-16 convs, no pooling
        enc, feat, torso, stack = _conv(c, 16, 3) + 2 * 2 * _conv(16, 16, 3), 16 * h * w, 256, (128,)
    elif kind == "minatar_mlp":
        enc, feat, torso, stack = 0, c * h * w, 256, (256,)
    else:
        raise AssertionError(kind)
    decoder, d = 0, torso
    for width in stack:
        decoder, d = decoder + _linear(d, width), width
    stacks = 1 if kind.endswith("shared_decoder") else 2
    return (enc + _linear(feat + games, torso) + stacks * decoder
            + _linear(d, actions) + _linear(d, 1))


def _minatar_input():
    """MinAtar's input as a run builds it: ``envs.minatar.channels`` channels on a 10x10 grid."""
    from byot_ray.config import Config
    return (Config().envs.minatar.channels, 10, 10), 6


ACCEPTS = {"atari": {"nature_cnn", "resnet", "shared_decoder"},
           "minatar": {"resnet", "minatar_cnn", "minatar_mlp", "minatar_resnet",
                       "minatar_shared_decoder"}}


def _inputs():
    return {"atari": ATARI, "minatar": _minatar_input()}


def _accepted():
    return [(kind, name) for name in ("atari", "minatar") for kind in KINDS if kind in ACCEPTS[name]]


def test_ablation_kinds_are_kinds():
    assert {"minatar_resnet", "minatar_shared_decoder"} <= set(KINDS)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("name", ["atari", "minatar"])
def test_every_kind_on_every_input(models, kind, name):
    """Output shapes wherever the kind takes the input, with and without conditioning; a
    ValueError naming the kind elsewhere."""
    shape, actions = _inputs()[name]
    if kind not in ACCEPTS[name]:
        with pytest.raises(ValueError, match=kind):
            build_model(kind, shape, actions)
        return
    torch.manual_seed(0)
    plain = models[kind] if INPUT_FOR[kind] == (shape, actions) else build_model(kind, shape, actions)
    cond = build_model(kind, shape, actions, num_games=5, game_conditioning=True)
    for m in (plain, cond):
        with torch.no_grad():
            logits, value = m(_obs(shape, batch=3), torch.tensor([0, 4, 2]))
        assert logits.shape == (3, actions) and value.shape == (3,)
        assert logits.dtype == value.dtype == torch.float32
        assert torch.isfinite(logits).all() and torch.isfinite(value).all()


def _shapes_only(kind, shape, actions, **kw):
    """The model on the meta device: parameter shapes and forward shapes, no init cost."""
    with torch.device("meta"):
        return build_model(kind, shape, actions, **kw)


@pytest.mark.parametrize("kind,name", _accepted())
def test_parameter_count_from_layer_sizes(kind, name):
    shape, actions = _inputs()[name]
    assert count_parameters(_shapes_only(kind, shape, actions)) == _expected_params(kind, shape, actions)
    assert count_parameters(_shapes_only(kind, shape, actions, num_games=7, game_conditioning=True)) \
        == _expected_params(kind, shape, actions, games=7)


def test_ablation_counts_by_hand():
    """The two MinAtar ablations on the 10x10x10 grid, 6 actions, written out in full."""
    conv, convs16 = 10 * 16 * 9 + 16, 4 * (16 * 16 * 9 + 16)     # 1,456 and 9,280
    heads = 128 * 6 + 6 + 128 + 1                                 # 903
    stack = 256 * 128 + 128                                       # 32,896
    assert count_parameters(build_model("minatar_resnet", *MINATAR)) \
        == conv + convs16 + (1600 * 256 + 256) + 2 * stack + heads == 487_287
    assert count_parameters(build_model("minatar_shared_decoder", *MINATAR)) \
        == conv + (1024 * 256 + 256) + stack + heads == 297_655
    assert count_parameters(build_model("minatar_cnn", *MINATAR)) \
        - count_parameters(build_model("minatar_shared_decoder", *MINATAR)) == stack


@pytest.mark.parametrize("kind,name", _accepted())
def test_conditioning_only_widens_the_encoder_output(kind, name):
    """Same encoder parameters (names and shapes), the torso's Linear gains exactly
    ``num_games`` input columns, every other parameter unchanged."""
    shape, actions, games = *_inputs()[name], 5
    plain = _shapes_only(kind, shape, actions, num_games=games)
    cond = _shapes_only(kind, shape, actions, num_games=games, game_conditioning=True)
    a = {k: tuple(p.shape) for k, p in plain.named_parameters()}
    b = {k: tuple(p.shape) for k, p in cond.named_parameters()}
    assert a.keys() == b.keys()
    changed = {k for k in a if a[k] != b[k]}
    assert changed == {"torso.0.weight"}
    (t, f), = [a["torso.0.weight"]]
    assert b["torso.0.weight"] == (t, f + games) and f == plain.encoder.out_features
    assert [tuple(p.shape) for p in plain.encoder.parameters()] == \
        [tuple(p.shape) for p in cond.encoder.parameters()]
    assert count_parameters(cond) - count_parameters(plain) == games * t
    obs = torch.zeros((2, *shape), dtype=torch.uint8, device="meta")
    assert plain.encoder(plain._prepare(obs)).shape == cond.encoder(cond._prepare(obs)).shape == (2, f)
    assert (plain.torso[0].in_features, cond.torso[0].in_features) == (f, f + games)


@pytest.mark.parametrize("kind,name", _accepted())
def test_conditioned_model_tells_games_apart(kind, name):
    """The same observation with two game ids gives two outputs (default init, no help)."""
    shape, actions = _inputs()[name]
    torch.manual_seed(3)
    m = build_model(kind, shape, actions, num_games=4, game_conditioning=True)
    obs = _obs(shape, batch=1).expand(4, *shape).contiguous()
    with torch.no_grad():
        logits, value = m(obs, torch.tensor([0, 1, 2, 3]))
        same_logits, same_value = m(obs, torch.tensor([2, 2, 2, 2]))
    for i in range(4):
        for j in range(i):
            assert not torch.equal(logits[i], logits[j]) and not torch.equal(value[i], value[j])
    assert (logits - logits[0]).abs().max() > 1e-6 and (value - value[0]).abs().max() > 1e-6
    assert torch.equal(same_logits, same_logits[:1].expand_as(same_logits))
    assert torch.equal(logits[2], same_logits[0]) and torch.equal(value[2], same_value[0])


def test_config_accepts_every_kind_and_names_a_bad_one():
    from typing import get_args, get_type_hints

    from byot_ray.config import ConfigError, ModelConfig, load_config

    assert get_args(get_type_hints(ModelConfig)["kind"]) == ("auto", *KINDS)
    for kind in ("minatar_resnet", "minatar_shared_decoder"):
        cfg = load_config("configs/smoke.yaml", [f"model.kind={kind}", "model.game_conditioning=true"])
        assert cfg.model.kind == kind and cfg.model.game_conditioning is True
    with pytest.raises(ConfigError, match=r"model\.kind.*minatar_resnet.*minatar_shared_decoder.*'minatar_resnt'"):
        load_config("configs/smoke.yaml", ["model.kind=minatar_resnt"])


class _IdleEnv:
    """Just enough of a VecEnv for PPOFineTuner's constructor; ``update`` never steps it."""

    def __init__(self, num_envs, obs_shape):
        self.num_envs, self.obs_shape = num_envs, obs_shape

    def reset(self):
        import numpy as np
        return np.zeros((self.num_envs, *self.obs_shape), dtype=np.uint8)


@pytest.mark.parametrize("kind", ["minatar_resnet", "minatar_shared_decoder"])
@pytest.mark.parametrize("cond", [False, True], ids=["plain", "one-hot"])
def test_ablation_kind_trains_one_step(kind, cond):
    """One PPO update and one distillation step on a fake batch: finite losses, every
    parameter moves."""
    from byot_ray.config import FinetuneConfig, PPOConfig
    from byot_ray.learning.distill import distill_loss
    from byot_ray.learning.ppo import PPOFineTuner, Rollout

    shape, actions = _minatar_input()
    torch.manual_seed(4)
    model = build_model(kind, shape, actions, num_games=3, game_conditioning=cond)
    before = {k: p.detach().clone() for k, p in model.named_parameters()}
    T, N = 4, 8
    tuner = PPOFineTuner(model, _IdleEnv(N, shape), PPOConfig(horizon=T, minibatches=2, epochs=1),
                         FinetuneConfig(updates=1, buffer_rollouts=1), "fake", 2, seed=0)
    g = torch.Generator().manual_seed(5)
    rollout = Rollout(obs=torch.randint(0, 2, (T, N, *shape), generator=g, dtype=torch.uint8),
                      actions=torch.randint(0, actions, (T, N), generator=g),
                      logprobs=torch.full((T, N), -math.log(actions)),
                      values=torch.zeros(T, N), rewards=torch.randn(T, N, generator=g),
                      terminated=torch.zeros(T, N, dtype=torch.bool),
                      truncated=torch.zeros(T, N, dtype=torch.bool),
                      valid=torch.ones(T, N, dtype=torch.bool), last_value=torch.zeros(N))
    stats = tuner.update(rollout)
    assert all(math.isfinite(v) for v in stats.values())
    assert all(not torch.equal(before[k], p) for k, p in model.named_parameters()), \
        [k for k, p in model.named_parameters() if torch.equal(before[k], p)]

    obs, ids = rollout.obs[0], torch.tensor([0, 1, 2, 0, 1, 2, 0, 1])
    logits, values = model(obs, ids)
    loss, _, _ = distill_loss(logits, values, torch.randn(N, actions, generator=g), torch.randn(N, generator=g),
                              ids, num_games=3)
    loss.backward()
    assert math.isfinite(loss.item())
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in model.parameters())
