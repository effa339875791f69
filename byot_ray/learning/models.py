"""Actor-critic networks for the multi-game BYOT agent (paper Appendix D-F).

One network plays every game of a suite: a single encoder, a single policy head over the
shared action space (18 = Atari full action space, 6 = MinAtar) and a single value head.
No game id is used unless ``game_conditioning=True`` (paper Appendix F), in which case a
one-hot game id is concatenated onto the flattened encoder output.

Every variant has the same shape::

    obs [B, C, H, W] --scale--> encoder --flatten--> (++ one-hot game id)
        --> torso: Linear(F [+G], T) + ReLU                        (shared by both heads)
        --> decoder: Linear+ReLU layers, separate for policy and critic
            (one stack used by both heads for ``shared_decoder``, ``minatar_shared_decoder``)
        --> policy head Linear(., A) -> logits [B, A];  value head Linear(., 1) -> value [B]

Layouts (the Atari kinds on 4x84x84 with 18 actions, the MinAtar kinds on 10x10x10 with 6;
``docs/models.md`` says how the Atari ones were inferred from the paper's parameter totals):

======================  ================================  ====  =============  ==========  ==========
kind                    encoder                           T     decoder        params      paper
======================  ================================  ====  =============  ==========  ==========
nature_cnn              Nature CNN -> 3136                1024  2 x (512,512)  4,874,931   4,876,979
resnet                  IMPALA CNN (64,128,64) -> 7744    1024  2 x (512,512)  10,551,315  10,881,891
shared_decoder          Nature CNN -> 3136                1024  1 x (512,512)  4,087,475   4,087,475
minatar_cnn             Conv3x3 16 -> 1024 (10x10 grid)   256   2 x (128,)     330,551     (none)
minatar_resnet          Conv3x3 16 pad + 2 res -> 1600    256   2 x (128,)     487,287     (none)
minatar_shared_decoder  Conv3x3 16 -> 1024                256   1 x (128,)     297,655     (none)
minatar_mlp             the grid flattened -> 1000        256   2 x (256,)     389,639     (none)
======================  ================================  ====  =============  ==========  ==========

``minatar_resnet`` and ``minatar_shared_decoder`` make the paper's two architecture
ablations (Appendix E, Fig. 6) on ``minatar_cnn``: the encoder made residual with the
decoder kept, or the decoder shared by both heads with the encoder kept.
``python -m byot_ray.model_report`` prints the full table, with game conditioning too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

KINDS: tuple[str, ...] = ("nature_cnn", "resnet", "shared_decoder", "minatar_cnn", "minatar_mlp",
                          "minatar_resnet", "minatar_shared_decoder")
"""The concrete model kinds; ``build_model`` also takes ``"auto"``."""

PAPER_PARAMS: dict[str, int] = {
    "nature_cnn": 4_876_979,
    "resnet": 10_881_891,
    "shared_decoder": 4_087_475,
}
"""Paper's total parameter counts (Appendix D/E) for 4x84x84 input and 18 actions."""

ATARI_OBS_SHAPE = (4, 84, 84)
ATARI_NUM_ACTIONS = 18
MINATAR_OBS_SHAPE = (10, 10, 10)
MINATAR_NUM_ACTIONS = 6

PRECISIONS: tuple[str, ...] = ("fp32", "bf16")
"""``model.precision``: the dtype of the learners' forward and backward passes."""


def learner_autocast(precision: str, device: torch.device | str):
    """Autocast for a learner's forward pass (PPO updates, distillation steps).

    ``bf16`` runs convolutions and matrix products in bfloat16, where CPUs with AMX or
    AVX512-BF16 and GPUs with tensor cores are 2-3x faster; weights, their gradients, the
    optimiser and the losses stay float32 (the caller casts the outputs up). Acting, the
    teachers' relabelling and every measurement stay float32. ``fp32`` is a no-op."""
    if precision not in PRECISIONS:
        raise ValueError(f"model.precision: expected one of {', '.join(PRECISIONS)}, got {precision!r}")
    device_type = torch.device(device).type
    return torch.autocast(device_type=device_type, dtype=torch.bfloat16, enabled=precision == "bf16")


def make_adam(params, lr: float, eps: float, fused: bool = False) -> torch.optim.Adam:
    """A learner's Adam; ``fused`` (``model.fused_adam``) updates all parameters in one fused
    kernel instead of torch's default multi-tensor loop: the same rule, other rounding."""
    return torch.optim.Adam(params, lr=lr, eps=eps, **({"fused": True} if fused else {}))


def learner_module(model: nn.Module, compile: bool = False) -> nn.Module:
    """What a learner's updates call: ``model`` itself, or (``model.compile``) a
    ``torch.compile`` wrapper sharing its parameters, so acting, relabelling, measures and
    checkpoints keep using the eager ``model``."""
    return torch.compile(model) if compile else model


def cpp_compiler() -> str | None:
    """The C++ compiler torch.compile (inductor) would use here, or None: without one, the
    first compiled update fails deep inside an actor, so the run checks this at start."""
    try:
        from torch._inductor.cpp_builder import get_cpp_compiler

        return get_cpp_compiler()
    except Exception:  # noqa: BLE001 - inductor raises its own error types; any means "none usable"
        return None


def native_bf16(device: torch.device | str = "cpu") -> bool:
    """Whether ``device`` runs bfloat16 natively (a CPU without it emulates it, slower than fp32)."""
    device = torch.device(device)
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported()
    try:
        return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):
        return False


NATURE_MIN_HW = 36  # smallest H, W the Nature CNN's valid 8/4, 4/2, 3/1 convs accept
MINATAR_MAX_HW = 32  # beyond this the flatten -> torso layer of minatar_cnn explodes
RESNET_CHANNELS = (64, 128, 64)
RESNET_BLOCKS = 2
MINATAR_CHANNELS = 16  # minatar_cnn's conv width, kept by its residual form
MINATAR_RESNET_BLOCKS = 2  # as in each IMPALA stack


@dataclass(frozen=True)
class Layout:
    encoder: str  # "nature" | "impala" | "minatar"
    torso: int  # width of the shared FC layer after the (conditioned) flattened encoder
    decoder: tuple[int, ...]  # hidden widths of the decoder stack(s)
    shared_decoder: bool  # one decoder stack for both heads instead of one per head
    obs_scale: float  # factor applied to integer (uint8) observations


LAYOUTS: dict[str, Layout] = {
    "nature_cnn": Layout("nature", 1024, (512, 512), False, 1.0 / 255.0),
    "resnet": Layout("impala", 1024, (512, 512), False, 1.0 / 255.0),
    "shared_decoder": Layout("nature", 1024, (512, 512), True, 1.0 / 255.0),
    "minatar_cnn": Layout("minatar", 256, (128,), False, 1.0),
    # gymnax-blines' MinAtar PPO network in our layout: the flattened grid, then two layers of
    # 256 to each head (the first shared)
    "minatar_mlp": Layout("flat", 256, (256,), False, 1.0),
    # the paper's two architecture ablations (Appendix E) applied to minatar_cnn: its conv made
    # residual, decoder unchanged; or its decoder shared by policy and critic, encoder unchanged
    "minatar_resnet": Layout("minatar_resnet", 256, (128,), False, 1.0),
    "minatar_shared_decoder": Layout("minatar", 256, (128,), True, 1.0),
}


# ----------------------------------------------------------------------------- encoders


def _conv_out(size: int, kernel: int, stride: int, padding: int = 0) -> int:
    return (size + 2 * padding - kernel) // stride + 1


class NatureEncoder(nn.Module):
    """Mnih et al. 2015 convolutions: 32-8x8/4, 64-4x4/2, 64-3x3/1, ReLU, flatten."""

    def __init__(self, in_channels: int, height: int, width: int):
        super().__init__()
        self.net = nn.Sequential(
            nn.Conv2d(in_channels, 32, 8, stride=4), nn.ReLU(),
            nn.Conv2d(32, 64, 4, stride=2), nn.ReLU(),
            nn.Conv2d(64, 64, 3, stride=1), nn.ReLU(),
            nn.Flatten(),
        )
        h, w = height, width
        for k, s in ((8, 4), (4, 2), (3, 1)):
            h, w = _conv_out(h, k, s), _conv_out(w, k, s)
        self.out_features = 64 * h * w

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class ResidualBlock(nn.Module):
    def __init__(self, channels: int):
        super().__init__()
        self.conv0 = nn.Conv2d(channels, channels, 3, padding=1)
        self.conv1 = nn.Conv2d(channels, channels, 3, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.conv1(F.relu(self.conv0(F.relu(x))))


class ConvSequence(nn.Module):
    """IMPALA stack: conv 3x3, max-pool 3x3/2 (padding 1), ``blocks`` residual blocks."""

    def __init__(self, in_channels: int, out_channels: int, blocks: int):
        super().__init__()
        self.conv = nn.Conv2d(in_channels, out_channels, 3, padding=1)
        self.pool = nn.MaxPool2d(3, stride=2, padding=1)
        self.blocks = nn.Sequential(*(ResidualBlock(out_channels) for _ in range(blocks)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.blocks(self.pool(self.conv(x)))


class ImpalaEncoder(nn.Module):
    """Espeholt et al. 2018 ResNet encoder (as in CleanRL's procgen PPO), ReLU, flatten."""

    def __init__(self, in_channels: int, height: int, width: int,
                 channels: tuple[int, ...] = RESNET_CHANNELS, blocks: int = RESNET_BLOCKS):
        super().__init__()
        stacks, c, h, w = [], in_channels, height, width
        for out in channels:
            stacks.append(ConvSequence(c, out, blocks))
            c, h, w = out, _conv_out(h, 3, 2, 1), _conv_out(w, 3, 2, 1)
        self.stacks = nn.Sequential(*stacks)
        self.out_features = c * h * w

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.flatten(F.relu(self.stacks(x)), 1)


class MinAtarEncoder(nn.Module):
    """Young & Tian 2019 MinAtar network's convolution: 16-3x3/1 (valid), ReLU, flatten."""

    def __init__(self, in_channels: int, height: int, width: int, channels: int = MINATAR_CHANNELS):
        super().__init__()
        self.net = nn.Sequential(nn.Conv2d(in_channels, channels, 3), nn.ReLU(), nn.Flatten())
        self.out_features = channels * (height - 2) * (width - 2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class MinAtarResNetEncoder(nn.Module):
    """minatar_cnn's encoder changed as the paper's ResNet changes the Nature CNN: a padded
    conv 3x3 to ``channels``, then ``blocks`` residual blocks of the same width (one IMPALA
    stack), ReLU, flatten. No max-pooling: the 10x10 grid is already smaller than the IMPALA
    encoder's 11x11 output on Atari, and a MinAtar object is one cell wide. As on Atari, the
    padded convs keep a larger map (10x10 vs 8x8), so the torso layer widens with it."""

    def __init__(self, in_channels: int, height: int, width: int,
                 channels: int = MINATAR_CHANNELS, blocks: int = MINATAR_RESNET_BLOCKS):
        super().__init__()
        self.conv = nn.Conv2d(in_channels, channels, 3, padding=1)
        self.blocks = nn.Sequential(*(ResidualBlock(channels) for _ in range(blocks)))
        self.out_features = channels * height * width

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.flatten(F.relu(self.blocks(self.conv(x))), 1)


class FlatEncoder(nn.Module):
    """No convolution: the observation flattened (an MLP's input)."""

    def __init__(self, in_channels: int, height: int, width: int):
        super().__init__()
        self.net = nn.Flatten()
        self.out_features = in_channels * height * width

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


_ENCODERS = {"nature": NatureEncoder, "impala": ImpalaEncoder, "minatar": MinAtarEncoder,
             "minatar_resnet": MinAtarResNetEncoder, "flat": FlatEncoder}


def _check_input_shape(kind: str, obs_shape: tuple[int, int, int]) -> None:
    """ValueError when ``kind`` cannot take observations of ``obs_shape``."""
    c, h, w = obs_shape
    enc = LAYOUTS[kind].encoder
    if enc == "nature" and (h < NATURE_MIN_HW or w < NATURE_MIN_HW):
        raise ValueError(
            f"model kind {kind!r} cannot take obs_shape {obs_shape}: its Nature-CNN encoder "
            f"needs H and W >= {NATURE_MIN_HW} (e.g. Atari 4x84x84); use 'minatar_cnn' "
            f"(or 'auto') for small grids")
    if enc in ("minatar", "minatar_resnet", "flat") and not (
            3 <= h <= MINATAR_MAX_HW and 3 <= w <= MINATAR_MAX_HW):
        raise ValueError(
            f"model kind {kind!r} cannot take obs_shape {obs_shape}: it is built for small "
            f"grids and needs 3 <= H, W <= {MINATAR_MAX_HW} (e.g. MinAtar 10x10x10); use "
            f"'nature_cnn' (or 'auto') for Atari frames")


# ------------------------------------------------------------------------------- model


def _mlp(in_features: int, widths: tuple[int, ...]) -> tuple[nn.Sequential, int]:
    layers: list[nn.Module] = []
    d = in_features
    for width in widths:
        layers += [nn.Linear(d, width), nn.ReLU()]
        d = width
    return nn.Sequential(*layers), d


class ActorCritic(nn.Module):
    """Multi-game actor-critic; see the module docstring for the layouts.

    ``forward(obs, game_ids=None) -> (logits [B, A] float32, value [B] float32)``.

    ``obs`` is ``[B, *obs_shape]``. Integer (uint8) observations are multiplied by
    ``obs_scale`` (1/255 for the Atari kinds, 1.0 for MinAtar's 0/1 grids); floating-point
    observations are taken as already scaled and only cast; bool becomes 0/1.
    ``game_ids`` ([B] integers in ``[0, num_games)``) is required when
    ``game_conditioning`` is on and ignored otherwise.
    """

    def __init__(self, kind: str, obs_shape: tuple[int, int, int], num_actions: int,
                 num_games: int = 1, game_conditioning: bool = False,
                 obs_scale: float | None = None):
        super().__init__()
        if kind not in LAYOUTS:
            raise ValueError(f"unknown model kind {kind!r}; valid kinds: {', '.join(KINDS)}")
        obs_shape = _as_obs_shape(obs_shape)
        if int(num_actions) < 1:
            raise ValueError(f"num_actions must be >= 1, got {num_actions}")
        if int(num_games) < 1:
            raise ValueError(f"num_games must be >= 1, got {num_games}")
        _check_input_shape(kind, obs_shape)
        layout = LAYOUTS[kind]

        self.kind = kind
        self.obs_shape = obs_shape
        self.num_actions = int(num_actions)
        self.num_games = int(num_games)
        self.game_conditioning = bool(game_conditioning)
        self.obs_scale = float(layout.obs_scale if obs_scale is None else obs_scale)
        self.shared_decoder = layout.shared_decoder

        c, h, w = obs_shape
        self.encoder = _ENCODERS[layout.encoder](c, h, w)
        cond = self.num_games if self.game_conditioning else 0
        self.torso = nn.Sequential(nn.Linear(self.encoder.out_features + cond, layout.torso),
                                   nn.ReLU())
        if layout.shared_decoder:
            self.decoder, d = _mlp(layout.torso, layout.decoder)
            d_pi = d_v = d
        else:
            self.policy_decoder, d_pi = _mlp(layout.torso, layout.decoder)
            self.value_decoder, d_v = _mlp(layout.torso, layout.decoder)
        self.policy_head = nn.Linear(d_pi, self.num_actions)
        self.value_head = nn.Linear(d_v, 1)
        self._init_weights()

    # CleanRL PPO-Atari init: orthogonal, gain sqrt(2) hidden, 0.01 policy, 1.0 value, 0 bias.
    def _init_weights(self) -> None:
        for m in self.modules():
            if isinstance(m, (nn.Conv2d, nn.Linear)):
                nn.init.orthogonal_(m.weight, math.sqrt(2))
                nn.init.zeros_(m.bias)
        nn.init.orthogonal_(self.policy_head.weight, 0.01)
        nn.init.orthogonal_(self.value_head.weight, 1.0)

    @property
    def spec(self) -> dict:
        """Keyword arguments that rebuild this architecture with ``build_model(**spec)``."""
        return {"kind": self.kind, "obs_shape": self.obs_shape, "num_actions": self.num_actions,
                "num_games": self.num_games, "game_conditioning": self.game_conditioning}

    def extra_repr(self) -> str:
        return (f"kind={self.kind!r}, obs_shape={self.obs_shape}, num_actions={self.num_actions},"
                f" num_games={self.num_games}, game_conditioning={self.game_conditioning}")

    def _prepare(self, obs) -> torch.Tensor:
        if not isinstance(obs, torch.Tensor):
            obs = torch.as_tensor(np.asarray(obs))
        if obs.dim() != 4 or tuple(obs.shape[1:]) != self.obs_shape:
            expected = "[B, " + ", ".join(str(s) for s in self.obs_shape) + "]"
            raise ValueError(f"{self.kind}: expected obs of shape {expected} "
                             f"(obs_shape={self.obs_shape}), got {tuple(obs.shape)}")
        dtype = self.policy_head.weight.dtype
        if obs.is_floating_point():
            return obs.to(dtype)
        if obs.dtype == torch.bool:
            return obs.to(dtype)
        return obs.to(dtype) * self.obs_scale

    def _one_hot(self, game_ids, batch: int, device) -> torch.Tensor:
        if game_ids is None:
            raise ValueError(f"{self.kind}: game_conditioning is on, so forward() needs "
                             f"game_ids (shape [{batch}], values in [0, {self.num_games}))")
        ids = torch.as_tensor(game_ids, device=device)
        if ids.dim() == 0:
            ids = ids.expand(batch)
        if ids.shape != (batch,) or ids.is_floating_point() or ids.dtype == torch.bool:
            raise ValueError(f"{self.kind}: game_ids must be an integer tensor of shape "
                             f"[{batch}], got {ids.dtype} {tuple(ids.shape)}")
        if batch and (int(ids.min()) < 0 or int(ids.max()) >= self.num_games):
            raise ValueError(f"{self.kind}: game_ids out of range [0, {self.num_games}): "
                             f"min {int(ids.min())}, max {int(ids.max())}")
        return F.one_hot(ids.long(), self.num_games)

    def features(self, obs, game_ids=None) -> torch.Tensor:
        """Torso output [B, T]: (conditioned) flattened encoder output through the shared FC."""
        x = self._prepare(obs)
        f = self.encoder(x)
        if self.game_conditioning:
            f = torch.cat([f, self._one_hot(game_ids, f.shape[0], f.device).to(f.dtype)], 1)
        return self.torso(f)

    def forward(self, obs, game_ids=None) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.features(obs, game_ids)
        if self.shared_decoder:
            h_pi = h_v = self.decoder(h)
        else:
            h_pi, h_v = self.policy_decoder(h), self.value_decoder(h)
        return self.policy_head(h_pi), self.value_head(h_v).squeeze(-1)

    def policy_from_features(self, h: torch.Tensor) -> torch.Tensor:
        """Logits [B, A] from the torso output of :meth:`features` (as ``forward`` does)."""
        return self.policy_head(self.decoder(h) if self.shared_decoder else self.policy_decoder(h))

    def value_from_features(self, h: torch.Tensor) -> torch.Tensor:
        """Value [B] from the torso output of :meth:`features` (as ``forward`` does)."""
        return self.value_head(self.decoder(h) if self.shared_decoder else self.value_decoder(h)).squeeze(-1)


def _as_obs_shape(obs_shape) -> tuple[int, int, int]:
    try:
        shape = tuple(int(s) for s in obs_shape)
    except TypeError:
        raise ValueError(f"obs_shape must be (C, H, W), got {obs_shape!r}") from None
    if len(shape) != 3 or min(shape) < 1:
        raise ValueError(f"obs_shape must be three positive ints (C, H, W), got {obs_shape!r}")
    return shape  # type: ignore[return-value]


def resolve_kind(kind: str, obs_shape: tuple[int, int, int]) -> str:
    """``"auto"`` -> nature_cnn for Atari-sized frames (H, W >= 36), minatar_cnn for grids."""
    if kind != "auto":
        if kind not in LAYOUTS:
            raise ValueError(f"unknown model kind {kind!r}; valid kinds: auto, "
                             f"{', '.join(KINDS)}")
        return kind
    _, h, w = _as_obs_shape(obs_shape)
    if h >= NATURE_MIN_HW and w >= NATURE_MIN_HW:
        return "nature_cnn"
    if h <= MINATAR_MAX_HW and w <= MINATAR_MAX_HW:
        return "minatar_cnn"
    raise ValueError(f"model kind 'auto' cannot pick a network for obs_shape {tuple(obs_shape)}:"
                     f" nature_cnn needs H, W >= {NATURE_MIN_HW}, minatar_cnn H, W <= "
                     f"{MINATAR_MAX_HW}; name a kind explicitly ({', '.join(KINDS)})")


def build_model(kind: str, obs_shape: tuple[int, int, int], num_actions: int,
                num_games: int = 1, game_conditioning: bool = False) -> ActorCritic:
    """Build the multi-game actor-critic; ``kind`` is one of ``KINDS`` or ``"auto"``."""
    return ActorCritic(resolve_kind(kind, obs_shape), _as_obs_shape(obs_shape), num_actions,
                       num_games=num_games, game_conditioning=game_conditioning)


def count_parameters(model: nn.Module) -> int:
    """Number of distinct parameters (trainable or not; shared tensors counted once)."""
    return sum(p.numel() for p in model.parameters())


__all__ = ["KINDS", "PAPER_PARAMS", "LAYOUTS", "Layout", "ActorCritic", "build_model",
           "resolve_kind", "count_parameters"]
