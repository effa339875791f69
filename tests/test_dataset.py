"""Expert datasets (``byot_ray.dataset``): what goes in comes out bit for bit, the same
seed writes the same bytes, and every kind of bad dataset is refused by name."""

import json
import shutil
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch
from conftest import starts_ray

from byot_ray.config import load_config
from byot_ray.batches.schema import GameLayout, decode_rows, encode_rows
from byot_ray.dataset import DatasetError, DatasetStream, ExpertDataset, collect, main
from byot_ray.learning.teachers import TeacherError

ROOT = Path(__file__).resolve().parent.parent
SEEN: list[np.ndarray] = []  # what the recording teacher was shown, call by call


class RecordingTeacher(torch.nn.Module):
    """A teacher whose outputs are a known function of the observation (so every label
    can be recomputed from the decoded states) and which records what it was shown."""

    def __init__(self, obs_shape, num_actions):
        super().__init__()
        self.obs_shape, self.num_actions = tuple(obs_shape), num_actions

    def forward(self, obs, game_ids=None):
        SEEN.append(obs.numpy().copy())
        return known_outputs(obs, self.num_actions)


def known_outputs(obs, num_actions):
    x = obs.float().flatten(1)
    logits = torch.stack([x[:, i::num_actions].mean(1) * (i + 1) for i in range(num_actions)], 1)
    return logits, x.sum(1) / 100.0


def recording_teacher(game, spec):
    return RecordingTeacher(spec.obs_shape, spec.num_actions)


def wrong_actions_teacher(game, spec):
    return RecordingTeacher(spec.obs_shape, spec.num_actions + 1)


TEACHER = "python:test_dataset:recording_teacher"


def _cfg(*overrides):
    return load_config(ROOT / "configs/smoke.yaml", ["games=[breakout, freeway]", "teachers.allow_code=true", *overrides])


def _collect(root, cfg=None, transitions=256, teacher=TEACHER, seed=0):
    cfg = cfg or _cfg()
    games = cfg.games
    return collect(cfg, games, {g: teacher for g in games}, root, transitions, seed=seed, say=lambda s: None)


def _bytes(root):
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(Path(root).rglob("*")) if p.is_file()}


# ----------------------------------------------------------------------------- rows


def _stacked_sequence(rng, T, N, k, c, h, w, resets):
    """Frame-stacked states as EnvPool makes them: each step pushes one frame; a reset
    fills the stack with copies of the new first frame."""
    obs = np.empty((T, N, k * c, h, w), np.uint8)
    for n in range(N):
        stack = np.repeat(rng.integers(0, 255, (1, c, h, w), dtype=np.uint8), k, 0)
        for t in range(T):
            if (t, n) in resets:
                stack = np.repeat(rng.integers(0, 255, (1, c, h, w), dtype=np.uint8), k, 0)
            elif t:
                stack = np.concatenate([stack[1:], rng.integers(0, 255, (1, c, h, w), dtype=np.uint8)])
            obs[t, n] = stack.reshape(k * c, h, w)
    return obs


@pytest.mark.parametrize("k,c", [(4, 1), (1, 10), (2, 3)])
def test_rows_round_trip_bit_exact(k, c):
    rng = np.random.default_rng(k)
    T, N, A, h, w = 12, 3, 5, 6, 7
    obs = _stacked_sequence(rng, T, N, k, c, h, w, resets={(4, 0), (5, 0), (9, 2)})
    obs[7, 1] = rng.integers(0, 255, obs[7, 1].shape, dtype=np.uint8)  # a stack that does not continue
    layout = GameLayout("g", 3, T, (k * c, h, w), k, A)
    arrays = dict(actions=rng.integers(0, A, (T, N)), rewards=rng.normal(size=(T, N)).astype(np.float32),
                  terminated=rng.random((T, N)) < 0.2, truncated=rng.random((T, N)) < 0.1,
                  logits=rng.normal(size=(T, N, A)).astype(np.float32),
                  values=rng.normal(size=(T, N)).astype(np.float32),
                  episode_ids=rng.integers(0, 1 << 40, (T, N)))
    table = encode_rows(layout, 0, obs, **arrays)
    heads = sum(x is not None for row in table.column("heads").to_pylist() for x in row)
    # each row's first step, the 3 resets (t=4 and t=5 of env 0, t=9 of env 2) and t=7, t=8 of env 1
    assert heads == (0 if k == 1 else N + 3 + 2)
    env_major = lambda a: np.swapaxes(a, 0, 1).reshape(T * N, *a.shape[2:])  # noqa: E731
    for rows in (table, table.take([2, 0])):  # each row decodes alone, in any order
        order = [int(e) for e in rows.column("env").to_pylist()]
        d = decode_rows(rows, layout)
        pick = lambda a: np.concatenate([np.swapaxes(a, 0, 1)[n] for n in order])  # noqa: E731
        assert d.obs.tobytes() == pick(obs).tobytes()
        assert d.logits.tobytes() == pick(arrays["logits"]).tobytes()
        assert d.values.tobytes() == pick(arrays["values"]).tobytes()
        assert (d.actions == pick(arrays["actions"])).all() and (d.episode_ids == pick(arrays["episode_ids"])).all()
        assert (d.terminated == pick(arrays["terminated"])).all() and (d.truncated == pick(arrays["truncated"])).all()
    assert decode_rows(table, layout).obs.tobytes() == env_major(obs).tobytes()


# ----------------------------------------------------------------------------- collecting


@pytest.mark.parametrize("cfg_args,games", [
    ((), ["breakout", "freeway"]),
    (("suite=atari5", "games=[Pong]", "envs.num_envs=2", "ppo.horizon=8", "eval.episodes=1",
      "envs.eval_num_envs=1", "envs.atari_eval.max_episode_steps=200", "model.kind=nature_cnn"), ["Pong"]),
], ids=["minatar", "atari"])
def test_collect_stores_exactly_what_the_expert_saw(tmp_path, cfg_args, games):
    cfg = _cfg(*cfg_args)
    SEEN.clear()
    root = _collect(tmp_path / "ds", cfg, transitions=cfg.envs.num_envs * cfg.ppo.horizon * 2)
    ds = ExpertDataset(root)
    T, N = cfg.ppo.horizon, cfg.envs.num_envs
    assert cfg.envs.eval_num_envs != N  # so the expert's evaluation calls are told apart by size
    calls = iter([o for o in SEEN if o.shape[0] == N])
    for g in games:
        seen = np.stack([next(calls) for _ in range(2 * T)])  # [2T, N, C, H, W]: chunk 0 then chunk 1
        d = ds.read_game(g)  # rows: chunk 0's N envs, then chunk 1's
        want = np.concatenate([np.swapaxes(seen[k * T:(k + 1) * T], 0, 1).reshape(N * T, *seen.shape[2:])
                               for k in range(2)])
        assert d.obs.tobytes() == want.tobytes()
        logits, values = known_outputs(torch.from_numpy(d.obs), ds.layout(g).num_actions)
        assert d.logits.tobytes() == logits.numpy().tobytes() and d.values.tobytes() == values.numpy().tobytes()
        # episode ids: env n's k-th game is (n << 32 | k), k counting up from 0 within the env
        ep = d.episode_ids.reshape(2, N, T).transpose(1, 0, 2).reshape(N, 2 * T)
        assert (ep >> 32 == np.arange(N)[:, None]).all()
        k = ep & 0xFFFFFFFF
        assert (k[:, 0] == 0).all() and (np.diff(k, axis=1) >= 0).all() and (np.diff(k, axis=1) <= 1).all()
        m = ds.manifest(g)
        assert m["transitions"] == 2 * T * N and m["expert_eval"]["episodes"] == cfg.eval.episodes
    if games == ["Pong"]:  # frames once: a row stores 1 frame per step and the 3 older ones only at its start
        heads = pq.read_table(ds.files("Pong")[0]).column("heads").to_pylist()
        assert all(row[0] is not None and sum(h is not None for h in row) < T for row in heads)


def test_same_seed_same_bytes_other_seed_other_data(tmp_path):
    a, b, c = (_collect(tmp_path / n, seed=s) for n, s in (("a", 0), ("b", 0), ("c", 1)))
    assert _bytes(a) == _bytes(b)
    assert ExpertDataset(a).read_game("breakout").obs.tobytes() != ExpertDataset(c).read_game("breakout").obs.tobytes()


def test_cut_short_collection_is_refused_then_finished(tmp_path):
    whole = _bytes(_collect(tmp_path / "whole"))
    root = _collect(tmp_path / "cut")
    (root / "game=freeway" / "_manifest.json").unlink()  # as if killed before freeway finished
    (root / "game=freeway" / "part-00001.parquet").unlink()
    with pytest.raises(DatasetError, match="game 'freeway' is incomplete.*run the same collect command"):
        ExpertDataset(root).files("freeway")
    _collect(root)
    assert _bytes(root) == whole


def test_existing_dataset_with_other_settings_is_left_alone(tmp_path):
    root = _collect(tmp_path / "ds")
    before = _bytes(root)
    with pytest.raises(DatasetError, match=r"other settings \(.*horizon"):
        _collect(root, _cfg("ppo.horizon=8"))
    with pytest.raises(DatasetError, match="transitions_per_game"):
        _collect(root, transitions=512)
    assert _bytes(root) == before


# ----------------------------------------------------------------------------- refusals


def test_dataset_that_does_not_fit_the_run_is_refused(tmp_path):
    root = _collect(tmp_path / "ds")
    ds = ExpertDataset(root)
    ds.check_run(_cfg(), ["breakout", "freeway"])
    with pytest.raises(DatasetError, match=r"'breakout' was collected with other env settings sticky_action_prob=0\.1 "
                                           r"\(this run: 0\.0\)"):
        ds.check_run(_cfg("envs.minatar.sticky_action_prob=0.0"), ["breakout"])
    with pytest.raises(DatasetError, match="no data for game 'asterix'"):
        ds.check_run(_cfg(), ["asterix"])
    meta = json.loads((root / "dataset.json").read_text())
    meta["games"]["breakout"]["num_actions"] = 4
    meta["games"]["freeway"]["frame_stack"] = 2
    (root / "dataset.json").write_text(json.dumps(meta))
    with pytest.raises(DatasetError, match=r"'breakout' has num_actions 4, this run's env gives 6"):
        ExpertDataset(root).check_run(_cfg(), ["breakout"])
    with pytest.raises(DatasetError, match=r"'freeway' has frame_stack 2, this run's env gives 1"):
        ExpertDataset(root).check_run(_cfg(), ["freeway"])
    meta["schema_version"] = 99
    (root / "dataset.json").write_text(json.dumps(meta))
    with pytest.raises(DatasetError, match="schema version 99; this byot_ray reads versions 1, 2"):
        ExpertDataset(root)
    with pytest.raises(DatasetError, match="no dataset.json"):
        ExpertDataset(tmp_path)


def test_a_dataset_of_schema_version_1_still_reads(tmp_path):
    """tests/data/dataset_v1: an Atari dataset (Pong, 2 envs x 8 steps x 2 chunks, 4-frame stacks)
    written by the first schema (heads stored uncoded), with the sha256 of every decoded array as
    that code read it. Today's reader gives the same arrays, and a part file of version 1 read
    straight goes to the distiller's decoder too."""
    import hashlib

    from byot_ray.batches.schema import layout_of
    from byot_ray.runtime.distiller import game_data

    root = shutil.copytree(ROOT / "tests/data/dataset_v1", tmp_path / "v1")
    want = json.loads((ROOT / "tests/data/dataset_v1.decoded_sha256.json").read_text())
    ds = ExpertDataset(root)
    assert ds.meta["schema_version"] == 1 and ds.layout("Pong").head_codec == "raw"
    ds.verify("Pong")
    d = ds.read_game("Pong")
    got = {k: hashlib.sha256(getattr(d, k).tobytes()).hexdigest() for k in want["Pong"] if k != "transitions"}
    assert got == {k: v for k, v in want["Pong"].items() if k != "transitions"}
    assert d.obs.shape == (want["Pong"]["transitions"], 4, 84, 84)
    part = pq.read_table(ds.files("Pong")[0])
    assert layout_of(part).head_codec == "raw"
    assert game_data(part).obs.numpy().tobytes() == d.obs[:16].tobytes()


def test_corrupt_or_truncated_files_are_named_with_the_row_group(tmp_path):
    root = _collect(tmp_path / "ds")
    ds = ExpertDataset(root)
    part = ds.files("breakout")[1]
    data = bytearray(part.read_bytes())
    data[len(data) // 3: len(data) // 3 + 64] = bytes(64)  # inside the row group's pages
    part.write_bytes(bytes(data))
    with pytest.raises(DatasetError, match=r"part-00001\.parquet: changed since it was written \(row group 0 of 1 "
                                           r"cannot be read"):
        ds.verify("breakout")
    last = ds.files("freeway")[-1]
    last.write_bytes(last.read_bytes()[:-100])
    with pytest.raises(DatasetError, match=r"part-00001\.parquet: changed .*truncated or not Parquet: its footer"):
        ds.verify("freeway")


def test_teacher_for_another_action_space_is_refused(tmp_path):
    with pytest.raises(TeacherError, match=r"expects observations \(10, 10, 10\) and 7 actions, but 'breakout' "
                                           r"gives observations \(10, 10, 10\) and has 6 actions"):
        _collect(tmp_path / "ds", teacher="python:test_dataset:wrong_actions_teacher")


def test_cli_errors_are_one_line_with_exit_code_2(tmp_path, capsys):
    assert main(["collect", "--config", str(ROOT / "configs/smoke.yaml"), "--transitions-per-game", "8",
                 "--out", str(tmp_path / "x"), "--expert", "breakout"]) == 2
    assert "expected GAME=SOURCE" in capsys.readouterr().err
    assert main(["info", str(tmp_path)]) == 2
    assert "no dataset.json" in capsys.readouterr().err


# ----------------------------------------------------------------------------- streaming


@pytest.fixture(scope="module")
@starts_ray
def local_ray():
    import ray

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    import threading

    for t in threading.enumerate():  # Ray Data's executors end after their streams close
        if t.name.startswith(("StreamingExecutor", "iter_threaded")):
            t.join(timeout=60)
    ray.shutdown()


def test_stream_is_a_seeded_function_of_the_position(tmp_path, local_ray):
    root = _collect(tmp_path / "ds", transitions=8 * 16 * 5)  # 5 files of 8 rows
    ds = ExpertDataset(root)
    key = lambda t: list(zip(t.column("chunk").to_pylist(), t.column("env").to_pylist()))  # noqa: E731
    streams = [DatasetStream(ds, "breakout", seed=s, rows_per_read=r) for s, r in ((0, 40), (0, 40), (1, 40), (0, 16))]
    stream, fresh, other, small = streams
    assert stream.files_per_read == 5 and small.files_per_read == 2
    pass0 = key(stream.take(0, 40))  # one read = one pass here
    every_row = [(k, n) for k in range(5) for n in range(8)]
    assert sorted(pass0) == every_row and pass0 != every_row  # every row once, shuffled
    further = [key(stream.take(40 + 7 * i, 7)) for i in range(3)]  # into the next pass
    assert key(fresh.take(47, 7)) == further[1] and key(fresh.take(54, 7)) == further[2]  # a restarted reader
    assert key(other.take(0, 40)) != pass0  # another seed, another order
    assert sorted(key(small.take(0, 80))) == sorted(every_row * 2)  # 5 reads of 2 files: two passes
    rows = small.take(3, 2)
    for s in streams:
        s.close()
    d = decode_rows(rows, ds.layout("breakout"))  # a streamed row decodes like the file's
    for j, (chunk, env) in enumerate(key(rows)):
        ref = decode_rows(pq.read_table(ds.files("breakout")[chunk]).slice(env, 1), ds.layout("breakout"))
        assert d.obs[j * 16:(j + 1) * 16].tobytes() == ref.obs.tobytes()


def test_prefetch_changes_no_row_and_has_the_next_read_ready(tmp_path, local_ray):
    """Prefetching reads r + 1 while r is served: the same rows at every position as without
    it; once the background read is done, crossing into it waits for nothing; a seek
    elsewhere reads in the caller and rows are still right."""
    root = _collect(tmp_path / "ds", transitions=8 * 16 * 5)  # 5 files of 8 rows; 2 files per read
    ds = ExpertDataset(root)
    key = lambda t: list(zip(t.column("chunk").to_pylist(), t.column("env").to_pylist()))  # noqa: E731
    plain = DatasetStream(ds, "breakout", seed=0, rows_per_read=16)
    ahead = DatasetStream(ds, "breakout", seed=0, rows_per_read=16, prefetch=True)
    positions = [(7 * i, 7) for i in range(12)]  # 84 rows: reads 0-5, over two passes
    for position, rows in positions:
        want = key(plain.take(position, rows))
        if ahead._pending is not None:
            ahead._pending[1].result()  # the distiller's phase: the background read has time to finish
        assert key(ahead.take(position, rows)) == want, position
    reads = len({plain._seek(p)[0] for p, r in positions} | {plain._seek(p + r - 1)[0] for p, r in positions})
    assert plain.reads_waited == reads and plain.reads_prefetched == 0
    assert ahead.reads_waited == 1 and ahead.reads_prefetched == reads - 1  # only the first read waited
    assert ahead._pending is not None and ahead._pending[0] == ahead._read_index + 1
    assert key(ahead.take(3, 5)) == key(DatasetStream(ds, "breakout", seed=0, rows_per_read=16).take(3, 5))
    assert ahead.reads_waited == 2  # back to read 0: read here, not the prefetched one
    for s in (plain, ahead):
        s.close()
    assert ahead._pending is None
