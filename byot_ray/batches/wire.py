"""Batch tables on the wire: sizes, and an optional compressed Arrow IPC form for slow links.

A table of :mod:`byot_ray.batches.schema` rows goes through ``ray.put`` / ``ray.get`` as it is
(zero-copy); :func:`serialize_table` wraps it in a compressed IPC stream instead where the
link is the bottleneck (``distill.ship_compression``: Atari frames compress 15-70x with zstd).
"""

from __future__ import annotations

import numpy as np
import pyarrow as pa

from byot_ray.batches.schema import num_transitions


def bytes_per_transition(table: pa.Table) -> float:
    """In-memory Arrow bytes per transition (``table.nbytes`` over rows x horizon): what goes
    on the wire."""
    return table.nbytes / max(num_transitions(table), 1)


def ipc_nbytes(table: pa.Table) -> int:
    """Size of the table as an Arrow IPC stream (schema + metadata + record batches)."""
    sink = pa.MockOutputStream()
    with pa.ipc.new_stream(sink, table.schema) as writer:
        writer.write_table(table)
    return int(sink.size())


def serialize_table(table: pa.Table, compression: str | None = "zstd") -> pa.Buffer:
    """The table as one Arrow IPC stream, buffers compressed with ``compression`` (``None``:
    uncompressed). zstd takes a real Atari final batch from ~7,160 B to a few hundred bytes
    per transition at a few ms per 1,000 transitions each way. Undo with
    :func:`deserialize_table`; ship the result with ``ray.put`` like the table itself."""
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
