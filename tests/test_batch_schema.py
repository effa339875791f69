"""The one batch schema (byot_ray.batches) for final batches on real EnvPool and MinAtar frames."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pytest
from conftest import starts_ray

from byot_ray.batches.final_batch import FinalBatch
from byot_ray.batches.schema import (COLUMNS, SchemaError, decode_final_batch, decode_rows, encode_final_batch,
                                     layout_of)
from byot_ray.batches.wire import bytes_per_transition, deserialize_table, ipc_nbytes, serialize_table

ATARI_ACTIONS = 18


# ----------------------------------------------------------------------------- data


def _atari_batch(num_envs: int, steps: int, *, max_episode_steps: int = 27000,
                 game: str = "Breakout-v5", seed: int = 0) -> FinalBatch:
    """A real EnvPool Atari rollout with random actions (paper's training settings)."""
    envpool = pytest.importorskip("envpool")
    env = envpool.make(
        game, env_type="gymnasium", num_envs=num_envs, seed=seed, full_action_space=True,
        episodic_life=True, reward_clip=True, stack_num=4, img_height=84, img_width=84,
        gray_scale=True, frame_skip=4, noop_max=30, use_fire_reset=True,
        repeat_action_probability=0.0, use_inter_area_resize=True,
        max_episode_steps=max_episode_steps)
    rng = np.random.default_rng(seed)
    o, _ = env.reset()
    obs = np.empty((steps, num_envs) + o.shape[1:], np.uint8)
    actions = rng.integers(0, ATARI_ACTIONS, (steps, num_envs))
    rewards = np.empty((steps, num_envs), np.float32)
    term = np.empty((steps, num_envs), bool)
    trunc = np.empty((steps, num_envs), bool)
    for t in range(steps):
        obs[t] = o  # the state the action is taken in; EnvPool autoresets on the next step
        o, r, term[t], trunc[t], _ = env.step(actions[t])
        rewards[t] = r
    env.close()
    return FinalBatch(game, 3, obs, actions, rewards, term, trunc,
                      rng.standard_normal((steps, num_envs, ATARI_ACTIONS)).astype(np.float32),
                      rng.standard_normal((steps, num_envs)).astype(np.float32))


def _minatar_frames(num_envs: int, steps: int, game: str = "breakout", channels: int = 10,
                    seed: int = 0):
    """Real MinAtar states [T, N, channels, 10, 10] (padded), actions, rewards, dones."""
    minatar = pytest.importorskip("minatar")
    rng = np.random.default_rng(seed)
    envs = [minatar.Environment(game, sticky_action_prob=0.1) for _ in range(num_envs)]
    for i, env in enumerate(envs):
        env.seed(seed + i)
        env.reset()
    num_actions = envs[0].num_actions()
    obs = np.zeros((steps, num_envs, channels, 10, 10), np.uint8)
    actions = rng.integers(0, num_actions, (steps, num_envs))
    rewards = np.zeros((steps, num_envs), np.float32)
    term = np.zeros((steps, num_envs), bool)
    for t in range(steps):
        for n, env in enumerate(envs):
            state = env.state()  # bool [10, 10, C]
            obs[t, n, : state.shape[2]] = state.transpose(2, 0, 1)
            rewards[t, n], term[t, n] = env.act(int(actions[t, n]))
            if term[t, n]:
                env.reset()
    return obs, actions, rewards, term, num_actions


def _minatar_batch(num_envs: int, steps: int, seed: int = 0) -> FinalBatch:
    obs, actions, rewards, term, A = _minatar_frames(num_envs, steps, seed=seed)
    rng = np.random.default_rng(seed + 1)
    return FinalBatch("breakout", 0, obs, actions, rewards, term, np.zeros_like(term),
                      rng.standard_normal((steps, num_envs, A)).astype(np.float32),
                      rng.standard_normal((steps, num_envs)).astype(np.float32))


def _env_major(obs: np.ndarray) -> np.ndarray:
    T, N = obs.shape[:2]
    return obs.transpose(1, 0, 2, 3, 4).reshape(T * N, *obs.shape[2:])


def _heads(table: pa.Table) -> np.ndarray:
    """bool [N, T]: which steps carry a stack head."""
    col = table.column("heads").combine_chunks().flatten()
    return ~np.asarray(col.is_null()).reshape(table.num_rows, -1)


def _num_heads(table: pa.Table) -> int:
    return int(_heads(table).sum())


@pytest.fixture(scope="module")
def atari_resets() -> FinalBatch:
    # max_episode_steps=16 forces truncation resets inside the batch.
    return _atari_batch(8, 64, max_episode_steps=16, seed=1)


@pytest.fixture(scope="module")
def atari_big() -> FinalBatch:
    return _atari_batch(32, 128, seed=2)


@pytest.fixture(scope="module")
def minatar_batch() -> FinalBatch:
    return _minatar_batch(16, 96)


# ----------------------------------------------------------------------------- round trip


def test_atari_round_trip_with_resets(atari_resets: FinalBatch) -> None:
    b = atari_resets
    T, N = b.actions.shape
    assert b.truncated.any(), "the batch should contain resets"
    table = encode_final_batch(b, frame_stack=4)
    assert table.column_names == list(COLUMNS)
    assert table.num_rows == N  # one row per env's T steps
    # Heads at t == 0 plus one after each reset (EnvPool refills the stack on reset).
    assert _num_heads(table) > N
    heads = _heads(table)
    assert heads[:, 0].all()
    # The codec's continuation test agrees with the data: no head where the stack goes on.
    cont = (b.obs[1:, :, :-1] == b.obs[:-1, :, 1:]).reshape(T - 1, N, -1).all(-1)
    assert np.array_equal(heads[:, 1:], ~cont.T)

    out = decode_final_batch(table)
    assert out.equals(b)
    assert out.obs.flags.c_contiguous and out.obs.flags.writeable

    states = decode_rows(table)
    assert np.array_equal(states.obs, _env_major(b.obs))
    assert np.array_equal(states.logits, b.logits.transpose(1, 0, 2).reshape(T * N, -1))
    assert np.array_equal(states.values, b.values.T.reshape(-1))
    assert np.array_equal(states.actions, b.actions.T.reshape(-1))
    layout = layout_of(table)
    assert (layout.game, layout.game_id, layout.horizon, layout.frame_stack) == (b.game, b.game_id, T, 4)
    # episode ids count each env's games: one more after every end
    ep = states.episode_ids.reshape(N, T)
    assert (ep >> 32 == np.arange(N)[:, None]).all()
    done = (b.terminated | b.truncated).T
    assert np.array_equal(np.diff(ep & 0xFFFFFFFF, axis=1), done[:, :-1].astype(np.int64))
    # each row decodes alone, in any order: a reader may slice and reorder rows
    picked = decode_rows(table.take([5, 2]))
    assert np.array_equal(picked.obs, np.concatenate([b.obs[:, 5], b.obs[:, 2]]))


def test_atari_bytes_per_transition(atari_big: FinalBatch) -> None:
    b = atari_big
    table = encode_final_batch(b, frame_stack=4)
    assert decode_final_batch(table).equals(b)
    bpt = bytes_per_transition(table)
    assert bpt <= 7200, bpt
    assert ipc_nbytes(table) / b.num_transitions <= 7200
    assert bpt < b.obs[0, 0].nbytes / 3  # vs 28,224 B for a stacked state alone
    assert table.schema.field("action").type == pa.list_(pa.uint8(), b.obs.shape[0])
    # Optional wire compression: much smaller and still lossless.
    for comp in ("zstd", "lz4", None):
        buf = serialize_table(table, compression=comp)
        back = deserialize_table(buf)
        assert back.equals(table) and decode_final_batch(back).equals(b)
        if comp:
            assert buf.size < table.nbytes / 4
    assert decode_final_batch(deserialize_table(
        np.frombuffer(serialize_table(table), np.uint8))).equals(b)


def test_zstd_heads(atari_resets: FinalBatch) -> None:
    table = encode_final_batch(atari_resets, frame_stack=4, head_codec="zstd")
    assert layout_of(table).head_codec == "zstd"
    assert decode_final_batch(table).equals(atari_resets)


def test_minatar_frame_stack_1(minatar_batch: FinalBatch) -> None:
    b = minatar_batch
    assert b.terminated.any(), "the batch should contain episode ends"
    table = encode_final_batch(b, frame_stack=1)
    assert _num_heads(table) == 0
    assert decode_final_batch(table).equals(b)
    assert np.array_equal(decode_rows(table).obs, _env_major(b.obs))
    # 1,000 B of frame + 6 logits + value + reward + action + episode id + dones + null head offsets.
    assert bytes_per_transition(table) < 1100


def test_multichannel_frames_stacked_with_resets() -> None:
    """frame_stack=3 of 10-channel MinAtar frames, stacks restarted at episode ends."""
    frames, actions, rewards, term, A = _minatar_frames(6, 40, seed=5)
    T, N, c = frames.shape[:3]
    k = 3
    obs = np.empty((T, N, k * c, 10, 10), np.uint8)
    for n in range(N):
        stack = [frames[0, n]] * k
        for t in range(T):
            if t > 0 and term[t - 1, n]:
                stack = [frames[t, n]] * k  # reset: stack refilled with the first frame
            else:
                stack = stack[1:] + [frames[t, n]]
            obs[t, n] = np.concatenate(stack)
    assert term.any()
    rng = np.random.default_rng(0)
    b = FinalBatch("breakout", 1, obs, actions, rewards, term, np.zeros_like(term),
                   rng.standard_normal((T, N, A)).astype(np.float32),
                   rng.standard_normal((T, N)).astype(np.float32))
    table = encode_final_batch(b, frame_stack=k)
    assert _num_heads(table) == N + int(term[:-1].sum())
    assert decode_final_batch(table).equals(b)
    assert np.array_equal(decode_rows(table).obs, _env_major(obs))


def test_random_obs_never_continue(atari_resets: FinalBatch) -> None:
    """Stacks that never continue: every row carries its own head, still lossless."""
    rng = np.random.default_rng(3)
    b = atari_resets
    obs = rng.integers(0, 256, size=b.obs[:8, :4].shape, dtype=np.uint8)
    rb = FinalBatch(b.game, b.game_id, obs, b.actions[:8, :4], b.rewards[:8, :4],
                    b.terminated[:8, :4], b.truncated[:8, :4], b.logits[:8, :4],
                    b.values[:8, :4])
    table = encode_final_batch(rb, frame_stack=4)
    assert _num_heads(table) == rb.num_transitions
    assert decode_final_batch(table).equals(rb)


def test_edge_shapes(atari_resets: FinalBatch) -> None:
    b = atari_resets
    # Fewer steps than stacked frames, and a single env.
    for T, N in ((2, 3), (1, 1), (5, 1)):
        sb = FinalBatch(b.game, b.game_id, b.obs[:T, :N], b.actions[:T, :N],
                        b.rewards[:T, :N], b.terminated[:T, :N], b.truncated[:T, :N],
                        b.logits[:T, :N], b.values[:T, :N])
        assert decode_final_batch(encode_final_batch(sb, 4)).equals(sb)
    # An action outside the action set is refused, naming the field.
    odd = b.actions[:4, :2].copy()
    odd[0, 0] = -1
    wide = FinalBatch(b.game, b.game_id, b.obs[:4, :2], odd,
                      b.rewards[:4, :2], b.terminated[:4, :2], b.truncated[:4, :2],
                      b.logits[:4, :2], b.values[:4, :2])
    with pytest.raises(ValueError, match="actions must be integers in"):
        encode_final_batch(wide, 4)


def test_errors(atari_resets: FinalBatch) -> None:
    with pytest.raises(ValueError, match="frame_stack"):
        encode_final_batch(atari_resets, frame_stack=3)
    table = encode_final_batch(atari_resets, frame_stack=4)
    with pytest.raises(SchemaError, match="byot_batch"):
        decode_final_batch(table.replace_schema_metadata(None))
    with pytest.raises(SchemaError, match="one whole final batch"):
        decode_final_batch(table.slice(1, 3))
    other = table.replace_schema_metadata({b"byot_batch": b'{"schema_version": 3}'})
    with pytest.raises(SchemaError, match="schema version 3"):
        decode_rows(other)
    # rows of two games under one layout are refused, never decoded as one game
    mixed = pa.concat_tables([table, table.set_column(0, "game_id", pa.array(np.full(8, 9, np.int16)))])
    with pytest.raises(SchemaError, match="one game per table"):
        decode_rows(mixed)


# ----------------------------------------------------------------------------- Ray


@pytest.fixture(scope="module")
@starts_ray
def local_ray():
    ray = pytest.importorskip("ray")
    started = not ray.is_initialized()
    if started:
        ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False)
    yield ray
    if started:
        ray.shutdown()


def test_ray_object_store_and_ray_data(local_ray, atari_resets: FinalBatch) -> None:
    ray = local_ray
    b = atari_resets
    table = encode_final_batch(b, frame_stack=4)

    @ray.remote(num_cpus=0)
    class Receiver:
        def receive(self, refs):
            t = ray.get(refs[0])
            return t, decode_final_batch(t)

    ref = ray.put(table)
    receiver = Receiver.remote()
    got, decoded = ray.get(receiver.receive.remote([ref]))
    assert got.equals(table)
    assert got.schema.equals(table.schema, check_metadata=True)
    assert decoded.equals(b)
    # The compressed wire form travels as well.
    wire_ref = ray.put(serialize_table(table))
    assert decode_final_batch(deserialize_table(ray.get(wire_ref))).equals(b)

    ds = ray.data.from_arrow_refs([ref])
    assert ds.count() == table.num_rows
    # Ray Data keeps the table (metadata included) when it is not transformed.
    back = pa.concat_tables([ray.get(r) for r in ds.to_arrow_refs()])
    assert decode_final_batch(back).equals(b)
    # Whole blocks (batch_size=None), one per table, in order: each decodes.
    other = _minatar_batch(2, 8)
    ds2 = ray.data.from_arrow_refs([ref, ray.put(encode_final_batch(other, 1))])
    blocks = list(ds2.iter_batches(batch_size=None, batch_format="pyarrow"))
    assert [blk.num_rows for blk in blocks] == [table.num_rows, 2]
    assert np.array_equal(decode_rows(blocks[0]).obs, _env_major(b.obs))
    assert np.array_equal(decode_rows(blocks[1]).obs, _env_major(other.obs))
    # Rows are self-contained: Ray Data's re-sliced batches decode each on its own.
    # (Drain the iterator: an abandoned one leaves Ray Data's executor thread running, and
    # its next call into Ray after the fixture's ray.shutdown() exits the whole process.)
    sliced = list(ds.iter_batches(batch_size=3, batch_format="pyarrow"))
    assert [blk.num_rows for blk in sliced] == [3, 3, 2]
    layout = layout_of(table)  # passed in case a transform dropped the metadata
    assert np.array_equal(np.concatenate([decode_rows(blk, layout).obs for blk in sliced]), _env_major(b.obs))
