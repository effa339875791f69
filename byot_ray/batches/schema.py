"""The one Arrow schema of recorded transitions: teachers' final batches on the wire and
expert datasets on disk are the same rows, read by the same decoder.

**One row is one env's run of T consecutive steps** (T = the layout's ``horizon``), so a row
is readable alone whatever way a reader slices, reorders or merges rows (Ray Data does all
three). A final batch ``[T, N, ...]`` becomes N rows; a dataset chunk likewise.

Frame-stacked states ``obs[t] = (f_{t-k+1}, ..., f_t)`` (channel axis, newest last, k =
``frame_stack`` frames of c channels) share k - 1 frames with their predecessor, so a row
carries each frame once:

* ``frames`` holds the newest frame of each of its T steps (T x c x H x W bytes);
* ``heads`` holds, at each step whose stack does not continue from the previous step of the
  row (its first step and after resets), the k - 1 older frames; elsewhere null. The
  continuation test is exact (``obs[t, :-c] == obs[t-1, c:]``), so the schema is lossless
  whatever the environment does. A head is XOR-delta coded against the next newer frame
  (the last one against the step's own frame) and compressed with ``head_codec`` (lz4 frame
  by default): EnvPool fills a fresh episode's stack with copies of its first frame, so a
  reset head becomes a few dozen bytes. MinAtar stacks one frame and has no heads.
* ``action``, ``reward``, ``terminated``, ``truncated``, ``logits``, ``value`` and
  ``episode_id`` (env n's k-th game is ``n << 32 | k``), one entry per step; ``game_id``,
  ``env`` and ``chunk`` (the dataset chunk the row came from; 0 in a final batch) once per row.

The layout (game, ids, shapes, head coding) and the schema version travel in the Arrow
schema metadata under ``byot_batch``. Version 1 was the expert datasets' first form (raw,
uncoded heads, under ``byot_dataset``): such files still read. A table whose metadata is
missing or of another version is refused, naming what it found.

On Atari (``4 x 84 x 84`` gray, 18 actions) a transition costs ~7,160 B (7,056 frame + 72
logits + the rest), against 28,224 B for the stacked state alone.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass

import numpy as np
import pyarrow as pa

from byot_ray.batches.final_batch import FinalBatch

SCHEMA_VERSION = 2
META_KEY = b"byot_batch"
V1_META_KEY = b"byot_dataset"  # version 1: expert datasets only, heads stored raw
RAW_HEADS = "raw"  # version 1's head coding: the k - 1 older frames as they are
DEFAULT_HEAD_CODEC = "lz4"  # pyarrow's lz4 frame codec; "zstd" is ~2x smaller, ~3x slower
COLUMNS = ("game_id", "env", "chunk", "frames", "heads", "episode_id", "action", "reward", "terminated",
           "truncated", "logits", "value")


class SchemaError(ValueError):
    """A table that is not rows of this schema, of another version, or inconsistent."""


@dataclass(frozen=True)
class GameLayout:
    """What a reader needs to rebuild one game's rows."""

    game: str
    game_id: int
    horizon: int  # T: steps per row
    obs_shape: tuple[int, int, int]  # (C, H, W) of a stacked state
    frame_stack: int  # k: frames per state
    num_actions: int
    head_codec: str = DEFAULT_HEAD_CODEC  # how heads are coded: a pyarrow codec, or RAW_HEADS (version 1)

    @classmethod
    def of(cls, spec, game_id: int, horizon: int) -> "GameLayout":
        """The layout of a game's rows of ``horizon`` steps (``spec``: its ``EnvSpec``)."""
        return cls(spec.game, game_id, horizon, tuple(spec.obs_shape), spec.frame_stack, spec.num_actions)

    @property
    def frame_shape(self) -> tuple[int, int, int]:
        c, h, w = self.obs_shape
        return (c // self.frame_stack, h, w)

    @property
    def frame_bytes(self) -> int:
        return int(np.prod(self.frame_shape))

    @property
    def version(self) -> int:
        return 1 if self.head_codec == RAW_HEADS else SCHEMA_VERSION

    def schema(self) -> pa.Schema:
        T, A = self.horizon, self.num_actions
        fields = [
            ("game_id", pa.int16()), ("env", pa.int32()), ("chunk", pa.int32()),
            ("frames", pa.binary(T * self.frame_bytes)),
            ("heads", pa.list_(pa.binary(), T)),  # null where the stack continues
            ("episode_id", pa.list_(pa.int64(), T)),
            ("action", pa.list_(pa.uint8(), T)),
            ("reward", pa.list_(pa.float32(), T)),
            ("terminated", pa.list_(pa.bool_(), T)),
            ("truncated", pa.list_(pa.bool_(), T)),
            ("logits", pa.list_(pa.float32(), T * A)),
            ("value", pa.list_(pa.float32(), T)),
        ]
        meta = dataclasses.asdict(self)
        if self.version == 1:  # as version 1 wrote it
            meta.pop("head_codec")
            return pa.schema(fields, metadata={V1_META_KEY: json.dumps({"schema_version": 1, **meta},
                                                                       sort_keys=True).encode()})
        meta = {"schema_version": SCHEMA_VERSION, **meta}
        return pa.schema(fields, metadata={META_KEY: json.dumps(meta, sort_keys=True).encode()})


@dataclass
class Trajectories:
    """Decoded rows, flattened row-major (transition ``r * T + t``: one env's steps together)."""

    obs: np.ndarray  # uint8 [R*T, C, H, W], full stacks
    actions: np.ndarray  # uint8 [R*T]
    rewards: np.ndarray  # float32 [R*T]
    terminated: np.ndarray  # bool [R*T]
    truncated: np.ndarray  # bool [R*T]
    logits: np.ndarray  # float32 [R*T, A]
    values: np.ndarray  # float32 [R*T]
    episode_ids: np.ndarray  # int64 [R*T]


# ----------------------------------------------------------------------------- encode


def episode_ids_of(terminated: np.ndarray, truncated: np.ndarray, first: np.ndarray | None = None) -> np.ndarray:
    """int64 ``[T, N]``: env n's k-th game is ``n << 32 | k``, k counting games that ended
    before step t (from ``first``, per env, else 0): what a final batch carries."""
    done = np.asarray(terminated, bool) | np.asarray(truncated, bool)
    T, N = done.shape
    count = np.zeros((T, N), np.int64)
    if T > 1:
        np.cumsum(done[:-1], axis=0, out=count[1:])
    if first is not None:
        count += np.asarray(first, np.int64)
    return np.arange(N, dtype=np.int64) << 32 | count


def _continues(obs: np.ndarray, k: int, c: int) -> np.ndarray:
    """bool [N, T] from time-major obs [T, N, C, H, W]: step t's k - 1 older frames equal
    step t - 1's k - 1 newest (exact, compared as bytes, on views: no copy of the states)."""
    T, N = obs.shape[:2]
    cont = np.zeros((T, N), bool)
    per_frame = obs[0, 0, :c].nbytes if T and N else 0
    shared = (k - 1) * per_frame
    word = np.uint64 if shared % 8 == 0 and per_frame % 8 == 0 else np.uint8  # 8x fewer compares
    flat = obs.reshape(T, N, -1).view(np.uint8)
    for t in range(1, T):
        cont[t] = (flat[t, :, :shared].view(word) == flat[t - 1, :, per_frame:per_frame + shared].view(word)).all(1)
    return cont.T


def _encode_heads(obs: np.ndarray, k: int, c: int, codec: str) -> pa.Array:
    """The ``heads`` column from time-major obs ``[T, N, C, H, W]``."""
    T, N = obs.shape[:2]
    R = N * T
    if k == 1 or R == 0:
        return pa.FixedSizeListArray.from_arrays(pa.nulls(R, pa.binary()), T)
    is_head = ~_continues(obs, k, c)  # [N, T]
    is_head[:, 0] = True
    rows = np.flatnonzero(is_head.reshape(-1))  # r = n * T + t
    n_idx, t_idx = np.divmod(rows, T)
    stacks = obs[t_idx, n_idx].reshape(len(rows), k, -1)  # [heads, k, c*H*W]
    deltas = np.bitwise_xor(stacks[:, :-1], stacks[:, 1:])  # each older frame against its next newer
    blobs = [pa.compress(d, codec=codec, asbytes=True) for d in deltas]
    lengths = np.zeros(R, np.int64)
    lengths[rows] = [len(b) for b in blobs]
    offsets = np.zeros(R + 1, np.int64)
    np.cumsum(lengths, out=offsets[1:])
    if offsets[-1] > np.iinfo(np.int32).max:
        raise ValueError("stack heads exceed 2 GiB; split the batch")
    valid = np.zeros(R, bool)
    valid[rows] = True
    heads = pa.Array.from_buffers(pa.binary(), R, [pa.py_buffer(np.packbits(valid, bitorder="little")),
                                                   pa.py_buffer(offsets.astype(np.int32)),
                                                   pa.py_buffer(b"".join(blobs))], null_count=R - len(rows))
    return pa.FixedSizeListArray.from_arrays(heads, T)




def _steps(values: np.ndarray, typ: pa.DataType, per_step: int = 1) -> pa.Array:
    """A ``[T, N, ...]`` array as N fixed-size lists of T x ``per_step`` values."""
    a = np.ascontiguousarray(np.swapaxes(np.asarray(values), 0, 1)).astype(typ.to_pandas_dtype(), copy=False)
    return pa.FixedSizeListArray.from_arrays(pa.array(a.reshape(-1), typ), a.shape[1] * per_step)


def encode_rows(layout: GameLayout, chunk: int, obs: np.ndarray, actions: np.ndarray,
                rewards: np.ndarray, terminated: np.ndarray, truncated: np.ndarray,
                logits: np.ndarray, values: np.ndarray, episode_ids: np.ndarray) -> pa.Table:
    """One chunk of time-major ``[T, N, ...]`` arrays as N rows, each frame stored once."""
    obs = np.asarray(obs)
    if obs.ndim != 5 or obs.shape[0] != layout.horizon or tuple(obs.shape[2:]) != tuple(layout.obs_shape):
        raise ValueError(f"obs of shape {obs.shape} does not match the layout "
                         f"(T={layout.horizon}, obs {tuple(layout.obs_shape)})")
    if obs.dtype != np.uint8:
        raise ValueError(f"obs must be uint8 frames, got {obs.dtype}")
    T, N = obs.shape[:2]
    k, (c, _, _), A = layout.frame_stack, layout.frame_shape, layout.num_actions
    if k < 1 or obs.shape[2] % k:
        raise ValueError(f"frame_stack={k} must be >= 1 and divide C={obs.shape[2]}")
    for name, arr in (("actions", actions), ("rewards", rewards), ("terminated", terminated),
                      ("truncated", truncated), ("values", values), ("episode_ids", episode_ids)):
        if np.shape(arr) != (T, N):
            raise ValueError(f"{name} must have shape {(T, N)}, got {np.shape(arr)}")
    if np.shape(logits) != (T, N, A):
        raise ValueError(f"logits must be [T, N, A] = {(T, N, A)}, got {np.shape(logits)}")
    actions = np.asarray(actions)
    if A > 256 or (actions.size and (not np.issubdtype(actions.dtype, np.integer)
                                     or actions.min() < 0 or actions.max() >= A)):
        raise ValueError(f"actions must be integers in [0, {A}) with at most 256 actions "
                         f"(got {actions.dtype}, {A} actions)")
    if layout.head_codec == RAW_HEADS:
        raise ValueError("version 1 (raw heads) is read, never written: encode with a pyarrow codec")
    if not pa.Codec.is_available(layout.head_codec):
        raise ValueError(f"head_codec {layout.head_codec!r} is not available in this pyarrow build")
    frames = np.ascontiguousarray(np.swapaxes(obs[:, :, -c:], 0, 1))  # [N, T, c, H, W]: newest frames only
    cols = [
        pa.array(np.full(N, layout.game_id, np.int16)),
        pa.array(np.arange(N, dtype=np.int32)),
        pa.array(np.full(N, chunk, np.int32)),
        pa.FixedSizeBinaryArray.from_buffers(pa.binary(T * layout.frame_bytes), N, [None, pa.py_buffer(frames)]),
        _encode_heads(obs, k, c, layout.head_codec),
        _steps(episode_ids, pa.int64()), _steps(actions, pa.uint8()), _steps(rewards, pa.float32()),
        _steps(terminated, pa.bool_()), _steps(truncated, pa.bool_()), _steps(logits, pa.float32(), A),
        _steps(values, pa.float32()),
    ]
    return pa.Table.from_arrays(cols, schema=layout.schema())


def encode_final_batch(batch: FinalBatch, frame_stack: int, head_codec: str = DEFAULT_HEAD_CODEC) -> pa.Table:
    """A teacher's final batch as N rows of T steps (chunk 0), each frame stored once.

    ``frame_stack`` is the number of frames stacked along ``obs``'s channel axis (4 for
    EnvPool Atari, 1 for MinAtar); ``head_codec`` any codec :func:`pyarrow.compress` accepts."""
    obs = np.asarray(batch.obs)
    if obs.ndim != 5:
        raise ValueError(f"obs must be [T, N, C, H, W], got shape {obs.shape}")
    if int(frame_stack) < 1 or obs.shape[2] % int(frame_stack):
        raise ValueError(f"frame_stack={frame_stack} must be >= 1 and divide C={obs.shape[2]}")
    if np.ndim(batch.logits) != 3:
        raise ValueError(f"logits must be [T, N, A], got shape {np.shape(batch.logits)}")
    layout = GameLayout(str(batch.game), int(batch.game_id), obs.shape[0], tuple(obs.shape[2:]),
                        int(frame_stack), int(np.shape(batch.logits)[2]), head_codec)
    episode_ids = episode_ids_of(batch.terminated, batch.truncated) if np.ndim(batch.terminated) == 2 \
        else np.zeros(np.shape(batch.terminated), np.int64)  # a bad shape is named by encode_rows
    return encode_rows(layout, 0, obs, batch.actions, batch.rewards, batch.terminated, batch.truncated,
                       batch.logits, batch.values, episode_ids)


# ----------------------------------------------------------------------------- decode


def num_transitions(table: pa.Table) -> int:
    """Rows x the layout's horizon."""
    return table.num_rows * layout_of(table).horizon


def layout_of(table_or_schema) -> GameLayout:
    """The layout a table or file carries in its schema metadata (version 2, or version 1's
    datasets); :class:`SchemaError` naming what is there otherwise."""
    schema = table_or_schema if isinstance(table_or_schema, pa.Schema) else table_or_schema.schema
    raw = schema.metadata or {}
    if META_KEY in raw:
        meta = json.loads(raw[META_KEY])
    elif V1_META_KEY in raw:
        meta = {**json.loads(raw[V1_META_KEY]), "head_codec": RAW_HEADS}
    else:
        raise SchemaError("not rows of a byot_ray batch: the schema metadata has no 'byot_batch' entry "
                          "(was it rewritten by a tool that drops metadata?)")
    version = meta.pop("schema_version", None)
    if version not in (1, SCHEMA_VERSION) or (version == 1) != (meta.get("head_codec") == RAW_HEADS):
        raise SchemaError(f"schema version {version!r}; this byot_ray reads versions 1 and {SCHEMA_VERSION}")
    meta["obs_shape"] = tuple(meta["obs_shape"])
    return GameLayout(**meta)


def _flat(table: pa.Table, name: str, dtype) -> np.ndarray:
    col = table.column(name).combine_chunks()
    if isinstance(col.type, pa.BaseExtensionType):
        col = col.storage
    return np.array(col.flatten().to_numpy(zero_copy_only=False), dtype=dtype)  # a writable copy


def _frames(table: pa.Table, layout: GameLayout) -> np.ndarray:
    """uint8 ``[R, T, c*H*W]``: every row's newest frames."""
    R, T, size = table.num_rows, layout.horizon, layout.horizon * layout.frame_bytes
    col = table.column("frames").combine_chunks()
    if not pa.types.is_fixed_size_binary(col.type) or col.type.byte_width != size:
        raise SchemaError(f"frames column of type {col.type}, the layout says binary({size})")
    if R == 0:
        return np.zeros((0, T, layout.frame_bytes), np.uint8)
    buf = np.frombuffer(col.buffers()[1], np.uint8)[col.offset * size:(col.offset + R) * size]
    return buf.reshape(R, T, layout.frame_bytes)


def _stacks(table: pa.Table, layout: GameLayout) -> np.ndarray:
    """uint8 ``[R*T, C, H, W]``: full stacked states, rebuilt from frames and heads."""
    R, T, k = table.num_rows, layout.horizon, layout.frame_stack
    c, h, w = layout.frame_shape
    chw = c * h * w
    frames = _frames(table, layout)
    if k == 1:
        return frames.reshape(R * T, c, h, w).copy()
    heads_col = table.column("heads").combine_chunks().flatten()  # R*T binaries, r*T + t
    valid = ~heads_col.is_null().to_numpy(zero_copy_only=False).reshape(R, T)
    if R and not valid[:, 0].all():
        raise SchemaError("a row's first step has no stack head: not rows of this schema")
    valid = valid.reshape(-1)
    blobs = heads_col.filter(pa.array(valid)).to_pylist()
    nbytes = (k - 1) * chw
    chain = np.empty((len(blobs), k, chw), np.uint8)
    head_rows = np.flatnonzero(valid)
    chain[:, -1] = frames.reshape(R * T, chw)[head_rows]
    for i, blob in enumerate(blobs):
        raw = blob if layout.head_codec == RAW_HEADS else \
            pa.decompress(blob, decompressed_size=nbytes, codec=layout.head_codec)
        chain[i, :-1] = np.frombuffer(raw, np.uint8).reshape(k - 1, chw)
    if layout.head_codec != RAW_HEADS:  # undo the XOR-delta, newest to oldest
        chain = np.bitwise_xor.accumulate(chain[:, ::-1], axis=1)[:, ::-1]
    heads = chain[:, :-1]  # [heads, k-1, chw], oldest first
    # Slot j (lag L = k-1-j) of step s is the frame of step s-L of the same row when that step
    # is at or after s's last head step; else it is frame (s-L) - start + (k-1) of that head.
    steps = np.arange(R * T)
    start = np.maximum.accumulate(np.where(valid, steps, 0))  # each step's last head step
    head_id = np.cumsum(valid) - 1
    lag = (k - 1) - np.arange(k)
    src = steps[:, None] - lag[None, :]
    out = np.empty((R, T, k, chw), np.uint8)
    for j in range(k):
        L = k - 1 - j
        if L < T:
            out[:, L:, j] = frames[:, :T - L]
    ri, rj = np.nonzero(src < start[:, None])
    out.reshape(R * T, k, chw)[ri, rj] = heads[head_id[ri], src[ri, rj] - start[ri] + (k - 1)]
    return out.reshape(R * T, k * c, h, w)


def decode_rows(table: pa.Table, layout: GameLayout | None = None) -> Trajectories:
    """Rows (any subset, in any order) back to full stacked states and labels; ``layout``
    defaults to the table's own (a reader that lost the metadata passes it)."""
    layout = layout or layout_of(table)
    if table.num_rows and set(table.column("game_id").unique().to_pylist()) != {layout.game_id}:
        raise SchemaError(f"rows of games {sorted(table.column('game_id').unique().to_pylist())} under the "
                          f"layout of game id {layout.game_id} ({layout.game}): one game per table")
    R, T = table.num_rows, layout.horizon
    return Trajectories(obs=_stacks(table, layout), actions=_flat(table, "action", np.uint8),
                        rewards=_flat(table, "reward", np.float32), terminated=_flat(table, "terminated", bool),
                        truncated=_flat(table, "truncated", bool),
                        logits=_flat(table, "logits", np.float32).reshape(R * T, layout.num_actions),
                        values=_flat(table, "value", np.float32), episode_ids=_flat(table, "episode_id", np.int64))


def decode_final_batch(table: pa.Table) -> FinalBatch:
    """A final batch back from its rows (envs 0..N-1 of one chunk, in order), time-major,
    in :class:`FinalBatch`'s dtypes."""
    layout = layout_of(table)
    envs = table.column("env").to_numpy()
    if not np.array_equal(envs, np.arange(table.num_rows)) or len(set(table.column("chunk").to_pylist())) > 1:
        raise SchemaError("not one whole final batch: its rows must be envs 0..N-1 of one chunk, in order")
    d = decode_rows(table, layout)
    N, T = table.num_rows, layout.horizon

    def tm(a: np.ndarray, dtype=None) -> np.ndarray:
        a = a.reshape(N, T, *a.shape[1:])
        return np.ascontiguousarray(np.swapaxes(a, 0, 1)).astype(dtype or a.dtype, copy=False)

    return FinalBatch(game=layout.game, game_id=layout.game_id, obs=tm(d.obs), actions=tm(d.actions, np.int64),
                      rewards=tm(d.rewards), terminated=tm(d.terminated), truncated=tm(d.truncated),
                      logits=tm(d.logits), values=tm(d.values))
