"""Arrow codec for :class:`~byot_ray.batch.FinalBatch`: what a teacher ships to the distiller.

A final batch is time-major ``[T, N, ...]`` with frame-stacked observations
``obs[t, n] = (f_{t-k+1}, ..., f_t)`` along the channel axis (newest frame last,
``k = frame_stack`` frames of ``c = C // k`` channels each). Consecutive states of one
env share ``k - 1`` frames, so the table carries each frame once:

* rows are **env-major** (row ``r = n * T + t``) so one env's states are contiguous;
* ``frame`` holds only the newest frame ``obs[t, n, -c:]`` of each state;
* ``stack_head`` holds the ``k - 1`` older frames, only on rows whose stack does *not*
  continue from the previous row of the same env (``t == 0`` and after resets); the
  continuation test is the exact comparison ``obs[t, n, :-c] == obs[t-1, n, c:]``, so
  the codec is lossless whatever the environment does. Elsewhere it is null.

A head is stored XOR-delta coded against the next newer frame (``h_i ^ h_{i+1}``, the
last one against the row's own ``frame``) and then compressed with a fast Arrow codec
(lz4 frame by default). Neighbouring Atari frames differ in few pixels, and EnvPool
fills a fresh episode's stack with copies of its first frame, so reset heads become
all-zero and cost a few dozen bytes.

On Atari (``4 x 84 x 84`` gray, 18 actions) a transition costs ~7,150 B in the table
(7,056 frame + 72 logits + 4 value + 4 reward + 1 action + 2 bits of dones + 4 B of
``stack_head`` offsets + the heads), against 28,224 B for the stacked state alone.

Rows are plain Arrow (the two tensor columns are the canonical
``arrow.fixed_shape_tensor`` extension), so the table goes through ``ray.put`` /
``ray.get`` zero-copy and Ray Data reads it (``ray.data.from_arrow_refs``; select
columns without ``stack_head`` before ``iter_torch_batches``). Stacks can only be rebuilt
from whole env sequences, i.e. from the table as encoded: use :func:`decode_states`.

:func:`serialize_table` / :func:`deserialize_table` optionally wrap the table in a
compressed Arrow IPC stream for slow links (Atari frames compress 15-70x with zstd).

Public API: :func:`encode_final_batch`, :func:`decode_final_batch`,
:func:`decode_states`, :func:`bytes_per_transition`,
:func:`ipc_nbytes`,
:func:`ipc_bytes_per_transition`, :func:`serialize_table`, :func:`deserialize_table`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np
import pyarrow as pa

from byot_ray.batch import FinalBatch

CODEC_VERSION = "1"
DEFAULT_HEAD_CODEC = "lz4"  # pyarrow's lz4 frame codec; "zstd" is ~2x smaller, ~3x slower
_META_KEYS = ("byot_codec", "game", "game_id", "T", "N", "frame_stack", "obs_shape",
              "dtypes", "num_actions", "head_codec")

COLUMNS = ("frame", "stack_head", "action", "reward", "terminated", "truncated",
           "logits", "value")


@dataclass
class DecodedStates:
    """What the distiller consumes, in table row order (env-major, ``r = n * T + t``)."""

    game: str
    game_id: int
    obs: np.ndarray  # uint8 [T*N, C, H, W], full stacks
    logits: np.ndarray  # float32 [T*N, A], final-teacher logits
    values: np.ndarray  # float32 [T*N], final-teacher values
    actions: np.ndarray  # [T*N], original dtype


# ----------------------------------------------------------------------------- encode


def encode_final_batch(batch: FinalBatch, frame_stack: int,
                       head_codec: str = DEFAULT_HEAD_CODEC) -> pa.Table:
    """Encode ``batch`` as an env-major Arrow table holding each frame once (lossless).

    ``frame_stack`` is the number of frames stacked along ``obs``'s channel axis
    (4 for EnvPool Atari, 1 for MinAtar). ``head_codec`` is any codec name that
    :func:`pyarrow.compress` accepts (``"lz4"``, ``"zstd"``, ...).
    """
    obs = np.ascontiguousarray(batch.obs)
    T, N, C, H, W = _check_batch(batch, frame_stack)
    if not pa.Codec.is_available(head_codec):
        raise ValueError(f"head_codec {head_codec!r} is not available in this pyarrow build")
    k = int(frame_stack)
    c = C // k
    chw = c * H * W
    R = T * N
    A = int(batch.logits.shape[2])

    # Newest frame of every state, env-major.
    newest = obs[:, :, C - c:]  # [T, N, c, H, W] view
    frames = np.ascontiguousarray(newest.transpose(1, 0, 2, 3, 4)).reshape(R, c, H, W)
    frame_col = pa.FixedShapeTensorArray.from_numpy_ndarray(frames)

    head_col = _encode_heads(obs, k, c, head_codec)

    action_col = pa.array(_narrow_actions(batch.actions, A).T.reshape(R))
    reward_col = pa.array(_env_major(batch.rewards))
    term_col = pa.array(_env_major(batch.terminated).astype(bool, copy=False))
    trunc_col = pa.array(_env_major(batch.truncated).astype(bool, copy=False))
    logits = np.ascontiguousarray(batch.logits.transpose(1, 0, 2)).reshape(R, A)
    logits_col = pa.FixedShapeTensorArray.from_numpy_ndarray(logits)
    value_col = pa.array(_env_major(batch.values))

    meta = {
        "byot_codec": CODEC_VERSION,
        "game": str(batch.game),
        "game_id": str(int(batch.game_id)),
        "T": str(T),
        "N": str(N),
        "frame_stack": str(k),
        "obs_shape": json.dumps([C, H, W]),
        "num_actions": str(A),
        "head_codec": head_codec,
        "dtypes": json.dumps({
            "obs": obs.dtype.str, "actions": np.asarray(batch.actions).dtype.str,
            "rewards": np.asarray(batch.rewards).dtype.str,
            "terminated": np.asarray(batch.terminated).dtype.str,
            "truncated": np.asarray(batch.truncated).dtype.str,
            "logits": np.asarray(batch.logits).dtype.str,
            "values": np.asarray(batch.values).dtype.str,
        }),
    }
    return pa.Table.from_arrays(
        [frame_col, head_col, action_col, reward_col, term_col, trunc_col, logits_col,
         value_col], names=list(COLUMNS), metadata=meta)


def _check_batch(batch: FinalBatch, frame_stack: int) -> tuple[int, int, int, int, int]:
    obs = batch.obs
    if obs.ndim != 5:
        raise ValueError(f"obs must be [T, N, C, H, W], got shape {obs.shape}")
    T, N, C, H, W = obs.shape
    if int(frame_stack) < 1 or C % int(frame_stack):
        raise ValueError(f"frame_stack={frame_stack} must be >= 1 and divide C={C}")
    for name in ("actions", "rewards", "terminated", "truncated", "values"):
        shape = np.shape(getattr(batch, name))
        if shape != (T, N):
            raise ValueError(f"{name} must have shape {(T, N)}, got {shape}")
    if np.ndim(batch.logits) != 3 or np.shape(batch.logits)[:2] != (T, N):
        raise ValueError(f"logits must be [T, N, A] with T, N = {(T, N)}, "
                         f"got {np.shape(batch.logits)}")
    return T, N, C, H, W


def _env_major(a: np.ndarray) -> np.ndarray:
    a = np.asarray(a)
    return np.ascontiguousarray(a.T).reshape(-1)


def _narrow_actions(actions: np.ndarray, num_actions: int) -> np.ndarray:
    """uint8 when every action fits (the usual case); otherwise the original dtype."""
    actions = np.asarray(actions)
    if actions.size == 0:
        return actions.astype(np.uint8) if num_actions <= 256 else actions
    if (num_actions <= 256 and np.issubdtype(actions.dtype, np.integer)
            and actions.min() >= 0 and actions.max() <= 255):
        return actions.astype(np.uint8)
    return actions


def _continues(obs: np.ndarray, k: int, c: int) -> np.ndarray:
    """bool [T, N]: state t's k-1 older frames equal state t-1's k-1 newest (exact)."""
    T, N, C = obs.shape[:3]
    cont = np.zeros((T, N), dtype=bool)
    if k == 1:
        cont[1:] = True
        return cont
    flat = obs.reshape(T, N, C, -1)
    n_bytes = (C - c) * flat.shape[-1] * obs.dtype.itemsize
    off = c * flat.shape[-1] * obs.dtype.itemsize
    # Compare in 8-byte words when the shared part is word-sized (8x fewer elements).
    word = np.uint64 if (n_bytes % 8 == 0 and off % 8 == 0) else np.uint8
    as_bytes = obs.reshape(T, N, -1).view(np.uint8)
    for t in range(1, T):
        old = as_bytes[t, :, :n_bytes].view(word)
        prev = as_bytes[t - 1, :, off:off + n_bytes].view(word)
        cont[t] = (old == prev).all(axis=1)
    return cont


def _encode_heads(obs: np.ndarray, k: int, c: int, codec: str) -> pa.Array:
    T, N, C = obs.shape[:3]
    R = T * N
    if k == 1 or R == 0:
        return pa.nulls(R, pa.binary())
    is_head = ~_continues(obs, k, c)  # [T, N]
    is_head[0] = True
    t_idx, n_idx = np.nonzero(is_head.T)[::-1]  # env-major order: sort by n, then t
    # XOR-delta each older frame against its next newer one (the newest against `frame`).
    stacks = obs[t_idx, n_idx].reshape(len(t_idx), k, -1)  # [num_heads, k, c*H*W]
    deltas = np.bitwise_xor(stacks[:, :-1], stacks[:, 1:])  # [num_heads, k-1, chw]
    blobs = [pa.compress(d, codec=codec, asbytes=True) for d in deltas]
    lengths = np.zeros(R, dtype=np.int64)
    rows = n_idx * T + t_idx
    lengths[rows] = [len(b) for b in blobs]
    offsets = np.zeros(R + 1, dtype=np.int64)
    np.cumsum(lengths, out=offsets[1:])
    if offsets[-1] > np.iinfo(np.int32).max:
        raise ValueError("stack heads exceed 2 GiB; split the batch")
    valid = np.zeros(R, dtype=bool)
    valid[rows] = True
    validity = pa.py_buffer(np.packbits(valid, bitorder="little"))
    data = pa.py_buffer(b"".join(blobs))
    return pa.Array.from_buffers(pa.binary(), R, [validity, pa.py_buffer(
        offsets.astype(np.int32)), data], null_count=R - len(rows))


# ----------------------------------------------------------------------------- decode


def _meta(table: pa.Table) -> dict:
    raw = table.schema.metadata or {}
    meta = {k.decode(): v.decode() for k, v in raw.items()}
    missing = [k for k in _META_KEYS if k not in meta]
    if missing:
        raise ValueError(f"not a byot_ray final-batch table: schema metadata lacks {missing}"
                         " (was it rewritten by a tool that drops metadata?)")
    if meta["byot_codec"] != CODEC_VERSION:
        raise ValueError(f"unsupported final-batch codec version {meta['byot_codec']!r}")
    return meta


def _column(table: pa.Table, name: str) -> pa.Array:
    col = table.column(name)
    return col.combine_chunks() if isinstance(col, pa.ChunkedArray) else col


def _tensor_to_numpy(arr: pa.Array, shape: tuple[int, ...], dtype: np.dtype) -> np.ndarray:
    """Tensor-ish column (fixed_shape_tensor, Ray's tensor type, (fixed) lists) to numpy."""
    if isinstance(arr.type, pa.BaseExtensionType):
        arr = arr.storage
    while pa.types.is_fixed_size_list(arr.type) or pa.types.is_list(arr.type) or \
            pa.types.is_large_list(arr.type):
        arr = arr.flatten()
    if isinstance(arr.type, pa.BaseExtensionType):
        arr = arr.storage
    out = arr.to_numpy(zero_copy_only=False)
    return out.astype(dtype, copy=False).reshape((-1, *shape))


def _primitive(table: pa.Table, name: str, dtype: str) -> np.ndarray:
    return _column(table, name).to_numpy(zero_copy_only=False).astype(np.dtype(dtype),
                                                                     copy=False)


def _out_buffer(out: np.ndarray | None, shape: tuple[int, ...], dtype: np.dtype) -> np.ndarray:
    if out is None:
        return np.empty(shape, dtype=dtype)
    if out.dtype != dtype or out.size != int(np.prod(shape)) or not out.flags.c_contiguous:
        raise ValueError(f"out must be a C-contiguous {dtype} array of {int(np.prod(shape))} "
                         f"elements, got {out.dtype} {out.shape}")
    return out.reshape(shape)


def _rebuild_stacks(table: pa.Table, meta: dict, time_major: bool,
                    out: np.ndarray | None = None) -> np.ndarray:
    """Full stacked observations, ``[T, N, C, H, W]`` or env-major ``[T*N, C, H, W]``."""
    T, N, k = int(meta["T"]), int(meta["N"]), int(meta["frame_stack"])
    C, H, W = json.loads(meta["obs_shape"])
    dtype = np.dtype(json.loads(meta["dtypes"])["obs"])
    c = C // k
    R = T * N
    if table.num_rows != R:
        raise ValueError(f"table has {table.num_rows} rows, metadata says T*N = {R}")
    frames = _tensor_to_numpy(_column(table, "frame"), (c * H * W,), dtype)  # [R, chw]
    out_shape = (T, N, C, H, W) if time_major else (R, C, H, W)
    if R == 0:
        return _out_buffer(out, out_shape, dtype)
    if k == 1:
        src_frames = frames.reshape(N, T, C * H * W)
        if time_major:
            src_frames = src_frames.transpose(1, 0, 2)
        res = _out_buffer(out, src_frames.shape, dtype)
        res[...] = src_frames
        return res.reshape(out_shape)

    heads_arr = _column(table, "stack_head")
    valid = ~np.asarray(heads_arr.is_null().to_numpy(zero_copy_only=False), dtype=bool)
    valid = valid.reshape(N, T)
    if not valid[:, 0].all():
        raise ValueError("corrupt table: first row of an env has no stack_head")
    head_rows = np.flatnonzero(valid.reshape(-1))  # env-major row ids of heads
    # Decompress heads (one call per head; heads are rare) and undo the XOR-delta.
    codec = meta["head_codec"]
    nbytes = (k - 1) * c * H * W * dtype.itemsize
    blobs = heads_arr.filter(pa.array(valid.reshape(-1))).to_pylist()
    chain = np.empty((len(blobs), k, c * H * W), dtype=dtype)
    for i, blob in enumerate(blobs):
        buf = pa.decompress(blob, decompressed_size=nbytes, codec=codec)
        chain[i, :-1] = np.frombuffer(buf, dtype=dtype).reshape(k - 1, -1)
    chain[:, -1] = frames[head_rows]
    rev = np.bitwise_xor.accumulate(chain[:, ::-1], axis=1)
    heads = rev[:, ::-1][:, :-1]  # [num_heads, k-1, chw], oldest first

    # For row r and slot j (lag L = k-1-j): the frame of row r-L when that row is at or
    # after r's last head row s, else frame i = (r-L) - s + (k-1) of head s.
    rows = np.arange(R)
    start = np.maximum.accumulate(np.where(valid.reshape(-1), rows, 0))  # s(r)
    head_id = np.cumsum(valid.reshape(-1)) - 1  # index into `heads`
    lag = (k - 1) - np.arange(k)  # [k]
    src = rows[:, None] - lag[None, :]  # [R, k] table row each slot would come from
    from_head = src < start[:, None]

    # Bulk copy: slot j of every row is the frame L rows earlier in the same env ...
    fr = frames.reshape(N, T, -1)
    if time_major:
        out = _out_buffer(out, (T, N, k, c * H * W), dtype)
        fr_t = fr.transpose(1, 0, 2)  # [T, N, chw] view
        for j in range(k):
            L = k - 1 - j
            if L < T:
                out[L:, :, j] = fr_t[:T - L]
    else:
        out = _out_buffer(out, (N, T, k, c * H * W), dtype)
        for j in range(k):
            L = k - 1 - j
            if L < T:
                out[:, L:, j] = fr[:, :T - L]
    # ... except where that crosses the row's last head: patch those from the heads.
    ri, rj = np.nonzero(from_head)
    n_i, t_i = np.divmod(ri, T)
    hi = src[ri, rj] - start[ri] + (k - 1)
    vals = heads[head_id[ri], hi]
    if time_major:
        out[t_i, n_i, rj] = vals
    else:
        out[n_i, t_i, rj] = vals
    return out.reshape(out_shape)


def decode_final_batch(table: pa.Table) -> FinalBatch:
    """Exact inverse of :func:`encode_final_batch` (every field bit-equal)."""
    meta = _meta(table)
    T, N, A = int(meta["T"]), int(meta["N"]), int(meta["num_actions"])
    dt = json.loads(meta["dtypes"])
    obs = _rebuild_stacks(table, meta, time_major=True)

    def tm(name: str, key: str) -> np.ndarray:
        return np.ascontiguousarray(_primitive(table, name, dt[key]).reshape(N, T).T)

    logits = _tensor_to_numpy(_column(table, "logits"), (A,), np.dtype(dt["logits"]))
    return FinalBatch(
        game=meta["game"], game_id=int(meta["game_id"]), obs=obs,
        actions=tm("action", "actions"), rewards=tm("reward", "rewards"),
        terminated=tm("terminated", "terminated"), truncated=tm("truncated", "truncated"),
        logits=np.ascontiguousarray(logits.reshape(N, T, A).transpose(1, 0, 2)),
        values=tm("value", "values"))


def decode_states(table: pa.Table, out: np.ndarray | None = None) -> DecodedStates:
    """Full stacked states plus teacher outputs in table (env-major) row order.

    Cheaper than :func:`decode_final_batch` for the distiller (no time-major transposes).
    ``out``: optional C-contiguous buffer of ``T*N*C*H*W`` elements of the obs dtype to
    decode the states into (reusing one buffer avoids page-faulting ~460 MB of fresh
    memory per Atari batch).
    """
    meta = _meta(table)
    A = int(meta["num_actions"])
    dt = json.loads(meta["dtypes"])
    return DecodedStates(
        game=meta["game"], game_id=int(meta["game_id"]),
        obs=_rebuild_stacks(table, meta, time_major=False, out=out),
        logits=np.array(_tensor_to_numpy(_column(table, "logits"), (A,),
                                         np.dtype(dt["logits"]))),
        values=np.array(_primitive(table, "value", dt["values"])),
        actions=np.array(_primitive(table, "action", dt["actions"])))


# ----------------------------------------------------------------------------- sizes


def bytes_per_transition(table: pa.Table) -> float:
    """In-memory Arrow bytes per row (``table.nbytes / num_rows``): what goes on the wire."""
    return table.nbytes / max(table.num_rows, 1)


def ipc_nbytes(table: pa.Table) -> int:
    """Size of the table as an Arrow IPC stream (schema + metadata + record batches)."""
    sink = pa.MockOutputStream()
    with pa.ipc.new_stream(sink, table.schema) as writer:
        writer.write_table(table)
    return int(sink.size())


def ipc_bytes_per_transition(table: pa.Table) -> float:
    """Serialized (IPC stream) bytes per row, cross-check for :func:`bytes_per_transition`."""
    return ipc_nbytes(table) / max(table.num_rows, 1)


# ----------------------------------------------------------------------------- wire


def serialize_table(table: pa.Table, compression: str | None = "zstd") -> pa.Buffer:
    """The table as one Arrow IPC stream, buffers compressed with ``compression``.

    Optional extra wire compression on top of the frame de-duplication: Atari frames
    have large flat regions, and zstd takes a real final batch from ~7,150 B to a few
    hundred bytes per transition at ~3-5 ms per 1,000 rows each way. ``None`` writes
    the buffers uncompressed. Undo with :func:`deserialize_table`; ship the result with
    ``ray.put`` like the table itself.
    """
    opts = pa.ipc.IpcWriteOptions(compression=compression)
    sink = pa.BufferOutputStream()
    with pa.ipc.new_stream(sink, table.schema, options=opts) as writer:
        writer.write_table(table)
    return sink.getvalue()


def deserialize_table(buf) -> pa.Table:
    """Inverse of :func:`serialize_table` (accepts a ``pa.Buffer``, bytes or uint8 array)."""
    if isinstance(buf, np.ndarray):
        buf = pa.py_buffer(buf)
    return pa.ipc.open_stream(buf).read_all()
