"""Expert datasets of trajectories *and policies* (paper Sec. V-B), on disk as Parquet.

    python -m byot_ray.dataset collect --config configs/minatar5.yaml \\
        --expert breakout=runs/.../experts/breakout/latest.pt --expert ... \\
        --transitions-per-game 100000 --out datasets/minatar5
    python -m byot_ray.dataset info datasets/minatar5

Each expert (any teacher of ``byot_ray.learning.teachers``) plays its game on the game's *training*
settings, acting by sampling from its own policy, and every state is stored with the
expert's logits and value, the action, reward, terminated/truncated and an episode id.

Layout: ``<out>/dataset.json`` (schema version, byot_ray version, seed, per game: env
settings, observation and frame layout, action space, the teacher's source and sha256,
the expert's evaluation score) and one folder per game, ``game=<name>/``, holding
``part-<k>.parquet`` (chunk k: ``num_envs`` rows) and, once the game is complete,
``_manifest.json`` (every file's rows and sha256). A game without its manifest was cut
short (the collector was killed): ``collect`` collects it again, readers refuse it.

Rows are those of ``byot_ray.batches.schema``, the schema teachers ship final batches in:
one row is one env's run of T consecutive steps (T = ``ppo.horizon``), each frame stored
once, readable alone whatever way a reader slices or merges rows (Ray Data does both).
Datasets of schema version 1 (older frames stored uncoded) still read.

The same seed and experts give the same files, byte for byte (no timestamps; seeded envs
and action sampling; the expert runs on CPU). Distillation streams a dataset through Ray
Data (``DatasetStream``: ``read_parquet`` a few files at a time, seeded shuffles, one game's rows per
stream) and never loads it whole.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import dataclasses
import hashlib
import json
import logging
import math
import os
import re
import shutil
import sys
import tempfile
import threading
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import torch

from byot_ray import __version__
from byot_ray.batches.schema import (DEFAULT_HEAD_CODEC, RAW_HEADS, GameLayout, SchemaError, Trajectories,
                                     decode_rows, encode_rows, layout_of)
from byot_ray.config import ConfigError, code_source_refusal, load_config
from byot_ray.envs import UnknownGameError, env_spec, make_vec_env, resolve_games, settings_for
from byot_ray.learning.evaluation import evaluate_game, score_summary
from byot_ray.files import fsync, write_atomic
from byot_ray.seeding import train_seed
from byot_ray.learning.teachers import TeacherError, load_teacher, source_hash

SCHEMA_VERSION = 2  # of dataset.json and the rows (byot_ray.batches.schema); version 1's datasets still read
READS_VERSIONS = (1, 2)
META_FILE = "dataset.json"
MANIFEST = "_manifest.json"
PART_NAME = re.compile(r"part-\d{5}\.parquet")  # the writer's part files; nothing else is read
SHA256 = re.compile(r"[0-9a-f]{64}")


class DatasetError(ValueError):
    """A dataset that does not exist, is incomplete or corrupt, or does not fit the run."""



# ----------------------------------------------------------------------------- collecting


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _write_json_atomic(path: Path, obj: dict) -> None:
    write_atomic(path, json.dumps(obj, indent=1, sort_keys=True) + "\n")


def _write_parquet_atomic(path: Path, table: pa.Table) -> None:
    """Parquet written to a temp file, fsynced, then renamed: a crash leaves no torn part."""
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=".parquet", dir=path.parent)
    os.close(fd)
    try:
        pq.write_table(table, tmp, compression="zstd", row_group_size=table.num_rows or None)
        fsync(tmp)
        os.replace(tmp, path)
        fsync(path.parent)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _game_dir(root: Path, game: str) -> Path:
    return root / f"game={game}"


def dataset_plan(cfg, games: list[str], experts: dict[str, str], transitions_per_game: int,
                 seed: int) -> dict:
    """``dataset.json`` for a collection: everything that fixes its bytes."""
    T, N = cfg.ppo.horizon, cfg.envs.num_envs
    chunks = math.ceil(transitions_per_game / (T * N))
    out = {"schema_version": SCHEMA_VERSION, "byot_ray_version": __version__, "seed": seed,
           "head_codec": DEFAULT_HEAD_CODEC, "horizon": T, "num_envs": N, "chunks_per_game": chunks,
           "transitions_per_game": chunks * T * N, "eval_episodes": cfg.eval.episodes,
           "eval_greedy": cfg.eval.greedy, "model_kind": cfg.model.kind, "games": {}}
    for gid, g in enumerate(games):
        spec = env_spec(g, settings_for(cfg, g, train=True))
        out["games"][g] = {
            "game_id": gid, "kind": spec.kind, "obs_shape": list(spec.obs_shape),
            "frame_stack": spec.frame_stack, "num_actions": spec.num_actions,
            "env_settings": dataclasses.asdict(settings_for(cfg, g, train=True)),
            "eval_env_settings": dataclasses.asdict(settings_for(cfg, g, train=False)),
            "teacher": experts[g], "teacher_sha256": source_hash(experts[g])}
    return out


def collect(cfg, games: list[str], experts: dict[str, str], out: str | Path,
            transitions_per_game: int, seed: int = 0, say=print) -> Path:
    """Write (or finish) the dataset at ``out``. A complete game is kept as it is; a game cut
    short is collected again from its start (the same bytes, as collection is seeded). An
    existing dataset made with other settings or experts is refused, never overwritten."""
    missing = [g for g in games if g not in experts]
    if missing:
        raise DatasetError(f"no expert for {missing}: pass --expert GAME=SOURCE for every game")
    for g in games:  # before anything is written
        refusal = code_source_refusal(f"--expert {g}", experts[g])
        if refusal and not cfg.teachers.allow_code:
            raise DatasetError(refusal)
    root = Path(out)
    plan = dataset_plan(cfg, games, experts, transitions_per_game, seed)
    meta_path = root / META_FILE
    if meta_path.exists():
        old = _read_meta(root)
        diff = [k for k in sorted(set(plan) | set(old)) if k != "games" and plan.get(k) != old.get(k)]
        diff += [f"games.{g}.{k}" for g in sorted(set(plan["games"]) | set(old["games"]))
                 for k in sorted(set(plan["games"].get(g, {})) | set(old["games"].get(g, {})))
                 if plan["games"].get(g, {}).get(k) != old["games"].get(g, {}).get(k)]
        if diff:
            raise DatasetError(f"{root} holds a dataset collected with other settings ({', '.join(diff[:6])} "
                               "differ); nothing was changed: choose another --out")
    root.mkdir(parents=True, exist_ok=True)
    _write_json_atomic(meta_path, plan)
    torch.set_num_threads(1)  # the same floating-point sums on every machine
    for g in games:
        gdir = _game_dir(root, g)
        if (gdir / MANIFEST).exists():
            say(f"{g}: complete, kept")
            continue
        if gdir.exists():
            say(f"{g}: cut short before, collecting it again")
            shutil.rmtree(gdir)
        _collect_game(cfg, g, plan, gdir, say)
    return root


class TrajectoryRecorder:
    """An expert playing its game on the training settings, one chunk of T steps of every
    env at a time, recorded as dataset rows. Actions are sampled from the expert's policy
    with a seeded generator; the expert's logits and value label every state. Used by the
    collector and, live, by ``algo=offline_pd`` without a dataset.

    With a ``driver`` (a network called like a teacher) and ``driven`` = k > 0, the first k
    envs act on the driver's policy instead (DAgger-style: the student's own states, still
    labelled by the expert); ``actions`` then holds what was played."""

    def __init__(self, teacher, env, layout: GameLayout, seed: int, driver=None, driven: int = 0):
        if driven and driver is None:
            raise ValueError("TrajectoryRecorder: driven envs need a driver")
        if not 0 <= driven <= env.num_envs:
            raise ValueError(f"TrajectoryRecorder: driven={driven} outside [0, {env.num_envs}] envs")
        self.teacher, self.env, self.layout = teacher, env, layout
        self.driver, self.driven = driver, int(driven)
        self.generator = torch.Generator().manual_seed(seed)
        n = env.num_envs
        self.obs = env.reset()
        self.episode = np.zeros(n, np.int64)
        self.new_episode_next = np.zeros(n, bool)  # the previous step was an autoreset step
        self.done_prev = np.zeros(n, bool)
        self.returns: list[float] = []  # whole-game returns of finished episodes
        self.inference_s = 0.0

    def record(self, chunk: int) -> pa.Table:
        n, keys = self.env.num_envs, ("obs", "actions", "rewards", "terminated", "truncated",
                                      "logits", "values", "episode_ids")
        buf = {k: [] for k in keys}
        for _ in range(self.layout.horizon):
            self.episode += self.new_episode_next
            self.new_episode_next = self.done_prev
            t = time.perf_counter()
            with torch.no_grad():
                logits, values = self.teacher(torch.from_numpy(self.obs))
            logits, values = logits.float(), values.float()
            acting = logits
            if self.driven:
                with torch.no_grad():
                    driver_logits = self.driver(torch.from_numpy(self.obs[:self.driven]))[0].float()
                acting = torch.cat([driver_logits, logits[self.driven:]])
            self.inference_s += time.perf_counter() - t
            action = torch.multinomial(torch.softmax(acting, -1), 1, generator=self.generator).squeeze(1)
            buf["obs"].append(self.obs)
            buf["logits"].append(logits.numpy())
            buf["values"].append(values.numpy())
            buf["actions"].append(action.numpy())
            buf["episode_ids"].append(np.arange(n, dtype=np.int64) << 32 | self.episode)
            self.obs, reward, term, trunc = self.env.step(action.numpy())
            buf["rewards"].append(np.asarray(reward, np.float32))
            buf["terminated"].append(np.asarray(term, bool))
            buf["truncated"].append(np.asarray(trunc, bool))
            self.done_prev = np.asarray(term, bool) | np.asarray(trunc, bool)
        self.returns += [r for r, _ in self.env.pop_episodes()]
        return encode_rows(self.layout, chunk, **{k: np.stack(v) for k, v in buf.items()})


def expert_evaluation(cfg, game: str, game_id: int, teacher, seed: int, episodes: int, greedy: bool) -> dict:
    """The expert's score by the evaluation protocol (``byot_ray.learning.evaluation``), on the
    evaluation settings and seeds the student is evaluated with: the recovery's denominator."""
    played = evaluate_game(cfg, game, game_id, teacher, seed, episodes, greedy)
    return {**score_summary(played.scores), "episodes": len(played)}


def _collect_game(cfg, game: str, plan: dict, gdir: Path, say) -> None:
    g = plan["games"][game]
    gid, T, N, seed = g["game_id"], plan["horizon"], plan["num_envs"], plan["seed"]
    settings = settings_for(cfg, game, train=True)
    spec = env_spec(game, settings)
    teacher = load_teacher(g["teacher"], game, spec, cfg.model.kind, allow_code=cfg.teachers.allow_code)
    layout = GameLayout.of(spec, gid, T)
    tmp = gdir.with_name(gdir.name + ".partial")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    files = []
    with make_vec_env(game, N, settings, seed=train_seed(seed, gid)) as env:
        recorder = TrajectoryRecorder(teacher, env, layout, seed=train_seed(seed, gid))
        for chunk in range(plan["chunks_per_game"]):
            table = recorder.record(chunk)
            name = f"part-{chunk:05d}.parquet"
            _write_parquet_atomic(tmp / name, table)
            files.append({"name": name, "rows": table.num_rows, "transitions": table.num_rows * T,
                          "sha256": _sha256(tmp / name)})
        returns = recorder.returns
    say(f"{game}: {len(files) * N * T:,} transitions in {len(files)} files; expert's mean training "
        f"return {np.mean(returns) if returns else float('nan'):.3f} over {len(returns)} games")
    evaluation = expert_evaluation(cfg, game, gid, teacher, seed, plan["eval_episodes"], plan["eval_greedy"])
    say(f"{game}: expert evaluation score {evaluation['score']:.3f} "
        f"[{evaluation['ci_low']:.3f}, {evaluation['ci_high']:.3f}] over {evaluation['episodes']} games")
    _write_json_atomic(tmp / MANIFEST, {
        "game": game, "files": files, "transitions": sum(f["transitions"] for f in files),
        "expert_eval": evaluation,
        "expert_train_return": float(np.mean(returns)) if returns else None,
        "expert_train_episodes": len(returns)})
    os.replace(tmp, gdir)


# ----------------------------------------------------------------------------- reading


def _read_meta(root: Path) -> dict:
    path = root / META_FILE
    if not path.is_file():
        raise DatasetError(f"{root}: no {META_FILE}; not a dataset of python -m byot_ray.dataset collect")
    try:
        meta = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise DatasetError(f"{path} cannot be read ({type(exc).__name__}: {exc})") from None
    if not isinstance(meta, dict) or meta.get("schema_version") not in READS_VERSIONS:
        version = meta.get("schema_version") if isinstance(meta, dict) else None
        raise DatasetError(f"{path}: schema version {version!r}; this byot_ray reads versions "
                           f"{', '.join(map(str, READS_VERSIONS))}")
    _check_meta(path, meta)
    return meta


def _count(value, least: int = 1) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= least


def _check_meta(path: Path, meta: dict) -> None:
    """Refuse a ``dataset.json`` without the fields a reader relies on, naming the field."""
    if not _count(meta.get("horizon")):
        raise DatasetError(f"{path}: horizon {meta.get('horizon')!r}: expected a whole number of steps >= 1")
    if meta["schema_version"] != 1 and not (isinstance(meta.get("head_codec"), str)
                                            and pa.Codec.is_available(meta["head_codec"])):
        raise DatasetError(f"{path}: head_codec {meta.get('head_codec')!r}: expected a codec of this pyarrow "
                           "(lz4, zstd, ...)")
    games = meta.get("games")
    if not isinstance(games, dict) or not games:
        raise DatasetError(f"{path}: games: expected a mapping of at least one game, got {games!r:.80}")
    for g, info in games.items():
        shape = info.get("obs_shape") if isinstance(info, dict) else None
        ok = (isinstance(shape, list) and len(shape) == 3 and all(_count(x) for x in shape)
              and all(_count(info.get(k), 0 if k == "game_id" else 1) for k in ("game_id", "frame_stack", "num_actions")))
        if not ok:
            raise DatasetError(f"{path}: games.{g}: expected game_id, obs_shape [C, H, W], frame_stack and "
                               "num_actions as whole numbers")


def _check_manifest(path: Path, manifest, horizon: int) -> dict:
    """A game's manifest as the collector writes it, or ``DatasetError`` naming the file and
    the entry: at least one file, each a part file of this folder by the writer's name
    (never a path), with a whole number of rows, their transitions and a sha256."""
    files = manifest.get("files") if isinstance(manifest, dict) else None
    if not isinstance(files, list):
        raise DatasetError(f"{path}: not a manifest of python -m byot_ray.dataset collect (no list of files)")
    if not files:
        raise DatasetError(f"{path}: lists no files (an empty game); collect it again")
    seen = set()
    for i, f in enumerate(files):
        name = f.get("name") if isinstance(f, dict) else None
        if not isinstance(name, str) or not PART_NAME.fullmatch(name) or name in seen:
            raise DatasetError(f"{path}: files[{i}]: name {name!r:.120} is not a part file of this folder "
                               "(part-NNNNN.parquet, each once)")
        seen.add(name)
        if not _count(f.get("rows")) or f.get("transitions") != f["rows"] * horizon:
            raise DatasetError(f"{path}: files[{i}] ({name}): rows {f.get('rows')!r} and transitions "
                               f"{f.get('transitions')!r}: expected rows >= 1 and transitions = rows x {horizon}")
        if not isinstance(f.get("sha256"), str) or not SHA256.fullmatch(f["sha256"]):
            raise DatasetError(f"{path}: files[{i}] ({name}): sha256 {f.get('sha256')!r:.80} is not a sha256")
    if manifest.get("transitions") != sum(f["transitions"] for f in files):
        raise DatasetError(f"{path}: transitions {manifest.get('transitions')!r} is not the sum over its files "
                           f"({sum(f['transitions'] for f in files)})")
    score = manifest.get("expert_eval", {}).get("score") if isinstance(manifest.get("expert_eval"), dict) else None
    if not isinstance(score, (int, float)) or isinstance(score, bool):
        raise DatasetError(f"{path}: expert_eval.score {score!r}: expected the expert's evaluation score")
    return manifest


class ExpertDataset:
    """A dataset on disk, checked: metadata, completeness, and (``verify``) every file."""

    def __init__(self, path: str | Path):
        self.root = Path(path)
        self.meta = _read_meta(self.root)
        self.games = list(self.meta["games"])
        self._manifests: dict[str, dict] = {}  # read once per game

    def layout(self, game: str) -> GameLayout:
        g = self._game(game)
        head_codec = RAW_HEADS if self.meta["schema_version"] == 1 else self.meta.get("head_codec")
        return GameLayout(game, g["game_id"], self.meta["horizon"], tuple(g["obs_shape"]),
                          g["frame_stack"], g["num_actions"], head_codec)

    def _game(self, game: str) -> dict:
        if game not in self.meta["games"]:
            raise DatasetError(f"{self.root}: no data for game {game!r} (it holds {', '.join(self.games)})")
        return self.meta["games"][game]

    def manifest(self, game: str) -> dict:
        if game not in self._manifests:
            self._game(game)
            path = _game_dir(self.root, game) / MANIFEST
            if not path.is_file():
                raise DatasetError(f"{self.root}: game {game!r} is incomplete (no {MANIFEST}: its collection "
                                   "was cut short); run the same collect command again to finish it")
            try:
                manifest = json.loads(path.read_text())
            except (OSError, ValueError) as exc:
                raise DatasetError(f"{path} cannot be read ({type(exc).__name__}: {str(exc)[:200]})") from None
            self._manifests[game] = _check_manifest(path, manifest, self.meta["horizon"])
        return self._manifests[game]

    def files(self, game: str) -> list[Path]:
        return [_game_dir(self.root, game) / f["name"] for f in self.manifest(game)["files"]]

    def rows(self, game: str) -> int:
        return sum(f["rows"] for f in self.manifest(game)["files"])

    def expert_score(self, game: str) -> float:
        return float(self.manifest(game)["expert_eval"]["score"])

    def check_run(self, cfg, games: list[str]) -> None:
        """Refuse a dataset that does not fit the run, naming the first mismatch."""
        for g in games:
            have = self._game(g)
            settings = settings_for(cfg, g, train=True)
            spec = env_spec(g, settings)
            want = {"env_settings": dataclasses.asdict(settings), "obs_shape": list(spec.obs_shape),
                    "frame_stack": spec.frame_stack, "num_actions": spec.num_actions}
            for key, value in want.items():
                if key == "env_settings":
                    bad = [k for k in value if have[key].get(k) != value[k]]
                    if bad:
                        raise DatasetError(
                            f"{self.root}: game {g!r} was collected with other env settings "
                            + ", ".join(f"{k}={have[key].get(k)!r} (this run: {value[k]!r})" for k in bad))
                elif have[key] != value:
                    raise DatasetError(f"{self.root}: game {g!r} has {key} {have[key]!r}, "
                                       f"this run's env gives {value!r}")
            self.manifest(g)

    def verify(self, game: str) -> None:
        """Every file of ``game`` in full: a plain file of the game's folder, as written
        (sha256), holding the rows its manifest says and the game's columns and layout (from
        the Parquet metadata). A bad one is named, with its row group where one is damaged."""
        folder, want = _game_dir(self.root, game).resolve(), self.layout(game)
        for f, path in zip(self.manifest(game)["files"], self.files(game)):
            if not path.is_file():
                raise DatasetError(f"{path}: missing (listed in {MANIFEST})")
            if path.is_symlink() or path.resolve().parent != folder:
                raise DatasetError(f"{path}: a link to {path.resolve()}, not a file of {folder}; a dataset is "
                                   "read from its own folder only")
            if _sha256(path) != f["sha256"]:
                raise DatasetError(f"{path}: changed since it was written ({_locate_damage(path)})")
            try:
                pf = pq.ParquetFile(path)
                have_layout = layout_of(pf.schema_arrow)
            except SchemaError as exc:
                raise DatasetError(f"{path}: {exc}") from None
            except Exception as exc:  # noqa: BLE001 - not Parquet, or not ours
                raise DatasetError(f"{path}: not a dataset file ({type(exc).__name__}: {str(exc)[:200]})") from None
            if pf.metadata.num_rows != f["rows"]:
                raise DatasetError(f"{path}: holds {pf.metadata.num_rows} rows, its {MANIFEST} says {f['rows']}")
            if have_layout != want or not pf.schema_arrow.equals(want.schema(), check_metadata=False):
                raise DatasetError(f"{path}: its columns or layout ({have_layout}) are not this game's ({want})")

    def read_game(self, game: str) -> Trajectories:
        """The whole of one game in memory (tests and small datasets; training streams)."""
        tables = [pq.read_table(p) for p in self.files(game)]
        return decode_rows(pa.concat_tables(tables), self.layout(game))


def _locate_damage(path: Path) -> str:
    """Which part of a Parquet file cannot be read: the footer, or a row group."""
    try:
        pf = pq.ParquetFile(path)
    except Exception as exc:  # noqa: BLE001 - any failure means the footer is damaged
        return f"truncated or not Parquet: its footer cannot be read ({type(exc).__name__})"
    for i in range(pf.num_row_groups):
        try:
            pf.read_row_group(i)
        except Exception as exc:  # noqa: BLE001
            return f"row group {i} of {pf.num_row_groups} cannot be read ({type(exc).__name__}: {exc})"
    return "its content differs from the manifest's sha256 although every row group reads"


class DatasetStream:
    """One game's rows streamed through Ray Data, in a seeded order that is a function of
    the position alone, so a restarted reader continues exactly where it was.

    The files are read in an endless sequence of passes, pass e in a permutation drawn
    from ``(seed, game_id, e)``. That sequence is cut into reads of about ``rows_per_read``
    rows (whole files, at most ``MAX_FILES_PER_READ``); each read is one Ray Data pipeline
    (``read_parquet``, order preserved) drained into memory and shuffled there with a
    permutation drawn from ``(seed, game_id, read)``. No Ray Data executor stays alive
    between reads (an idle one polls: five of them took most of two cores).
    ``take(position, rows)`` returns rows ``[position, position + rows)`` of the sequence.

    With ``prefetch``, a take served from read r starts read r + 1 in a background thread
    (not the take that had to wait for r), so the distiller's phase can hide the next read
    where a CPU is free for it (on 2 cores it saved no time: README). A read's rows are a
    function of its index alone, so prefetching changes no row; it holds two reads in
    memory instead of one (the dataset never is).
    """

    MAX_FILES_PER_READ = 256  # a pipeline costs ~3 s to start plus ~8 ms per file (2 cores)

    def __init__(self, dataset: ExpertDataset, game: str, seed: int, rows_per_read: int,
                 prefetch: bool = False):
        manifest = dataset.manifest(game)["files"]
        self.files = [str(p) for p in dataset.files(game)]
        self.file_rows = [int(f["rows"]) for f in manifest]
        self.total = sum(self.file_rows)
        self.layout = dataset.layout(game)
        self.seed = seed
        mean_rows = self.total / len(self.files)
        self.files_per_read = int(min(self.MAX_FILES_PER_READ, max(1, round(rows_per_read / mean_rows))))
        self._read_index, self._read_start, self._rows = -1, 0, None
        self.prefetch = prefetch
        self._pending: tuple[int, concurrent.futures.Future] | None = None  # (read, its rows)
        self.reads_waited = self.reads_prefetched = 0  # loads read in the caller / found ready

    def _file_sequence(self, start: int, count: int) -> list[int]:
        """Files ``[start, start + count)`` of the endless sequence of passes."""
        n, out = len(self.files), []
        for i in range(start, start + count):
            e, k = divmod(i, n)
            if k == 0 or not out:
                order = np.random.default_rng([self.seed, self.layout.game_id, e]).permutation(n)
            out.append(int(order[k]))
        return out

    def _read_rows(self, read: int) -> int:
        return sum(self.file_rows[i] for i in self._file_sequence(read * self.files_per_read, self.files_per_read))

    def _read_table(self, read: int) -> pa.Table:
        """Read ``read``'s files (one Ray Data pipeline, order preserved), shuffled."""
        import ray.data  # deferred: 5.0 s to import (measured), only where a dataset is streamed

        ctx = ray.data.DataContext.get_current()
        ctx.execution_options.preserve_order = True
        ctx.enable_progress_bars = False
        logging.getLogger("ray.data").setLevel(logging.WARNING)  # no execution plan per read
        warnings.filterwarnings("ignore", message=".*concurrent tasks for 'ListFiles'")
        files = [self.files[i] for i in self._file_sequence(read * self.files_per_read, self.files_per_read)]
        ds = ray.data.read_parquet(files)  # its tasks take the CPU the plan leaves (0 CPU: unbounded workers)
        table = pa.concat_tables(list(ds.iter_batches(batch_size=None, batch_format="pyarrow"))).combine_chunks()
        order = np.random.default_rng([self.seed, self.layout.game_id, read, 1]).permutation(table.num_rows)
        return table.take(order)

    def _start_read(self, read: int) -> None:
        """Read ``read`` in a daemon thread (one that never blocks the process's exit)."""
        future: concurrent.futures.Future = concurrent.futures.Future()

        def work():
            try:
                future.set_result(self._read_table(read))
            except BaseException as exc:  # noqa: BLE001 - raised where the read is taken
                future.set_exception(exc)
        threading.Thread(target=work, name=f"prefetch-read-{read}", daemon=True).start()
        self._pending = (read, future)

    def _load(self, read: int) -> None:
        pending, self._pending = self._pending, None
        if pending is not None and pending[0] == read:
            ready = pending[1].done()
            self.reads_prefetched, self.reads_waited = self.reads_prefetched + ready, self.reads_waited + (not ready)
            self._rows = pending[1].result()  # a failed read raises here, as it would have unprefetched
        else:  # the first read, a seek elsewhere: an unwanted prefetch is left to finish unread
            self.reads_waited += 1
            self._rows = self._read_table(read)
        self._read_index = read
        expected = self._read_rows(read)
        if self._rows.num_rows != expected:  # else take() would wait forever for the rows missing
            files = [Path(self.files[i]).name for i in self._file_sequence(read * self.files_per_read,
                                                                              self.files_per_read)]
            raise DatasetError(f"game {self.layout.game!r}: read {read} ({', '.join(files)}) gave "
                               f"{self._rows.num_rows} rows, its {MANIFEST} says {expected}: the dataset "
                               "changed after it was verified")

    def _seek(self, position: int) -> tuple[int, int]:
        """(read, offset in it) of ``position``; reads before it are only counted."""
        read, start = 0, 0
        if self._read_index >= 0 and position >= self._read_start:
            read, start = self._read_index, self._read_start
        while position >= start + (n := self._read_rows(read)):
            read, start = read + 1, start + n
        return read, start

    def close(self) -> None:
        """Drop the read in memory (and forget a prefetch in flight)."""
        self._rows, self._read_index, self._read_start, self._pending = None, -1, 0, None

    def take(self, position: int, rows: int) -> pa.Table:
        out, have, waited = [], 0, self.reads_waited
        while have < rows:
            read, start = self._seek(position + have)
            if read != self._read_index:
                self._load(read)
                self._read_start = start
            offset = position + have - start
            part = self._rows.slice(offset, rows - have)
            out.append(part)
            have += part.num_rows
        if self.prefetch and self._pending is None and self.reads_waited == waited:
            # not in a call that read in the caller: at the start every reader reads its
            # first rows at once, and prefetches then only slow those reads down
            self._start_read(self._read_index + 1)
        return pa.concat_tables(out).combine_chunks()


# ----------------------------------------------------------------------------- command line


def _parse_experts(items: list[str]) -> dict[str, str]:
    out = {}
    for item in items:
        game, sep, source = item.partition("=")
        if not sep or not game or not source:
            raise DatasetError(f"--expert {item!r}: expected GAME=SOURCE (a .pt, rllib:<dir> or python:<mod>:<attr>)")
        out[game] = source
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m byot_ray.dataset", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    c = sub.add_parser("collect", help="run experts and write their dataset")
    c.add_argument("--config", default="configs/default.yaml")
    c.add_argument("--expert", action="append", default=[], metavar="GAME=SOURCE")
    c.add_argument("--experts-dir", help="a ppo_experts run's experts/ folder: <dir>/<game>/latest.pt")
    c.add_argument("--transitions-per-game", type=int, required=True)
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--allow-code", action="store_true",
                   help="allow experts that run code when loaded (rllib:<dir> unpickles, python:<mod>:<attr> "
                        "imports); the same as teachers.allow_code=true")
    c.add_argument("--out", required=True)
    c.add_argument("overrides", nargs="*", help="config overrides key=value")
    i = sub.add_parser("info", help="say what a dataset holds, and check it")
    i.add_argument("path")
    args = p.parse_args(argv)
    try:
        if args.command == "info":
            ds = ExpertDataset(args.path)
            for g in ds.games:
                ds.verify(g)
                m = ds.manifest(g)
                print(f"{g}: {m['transitions']:,} transitions, expert score {m['expert_eval']['score']:.3f}, "
                      f"teacher {ds.meta['games'][g]['teacher']}")
            return 0
        cfg = load_config(args.config, [*args.overrides, *(["teachers.allow_code=true"] if args.allow_code else [])])
        games = resolve_games(cfg.suite, cfg.games)
        experts = {g: str(Path(args.experts_dir) / g / "latest.pt") for g in games} if args.experts_dir else {}
        experts.update(_parse_experts(args.expert))
        if args.transitions_per_game < 1:
            raise DatasetError(f"--transitions-per-game: expected a value >= 1, got {args.transitions_per_game}")
        root = collect(cfg, games, experts, args.out, args.transitions_per_game, args.seed,
                       say=lambda s: print(f"[byot_ray.dataset] {s}", flush=True))
        print(f"[byot_ray.dataset] dataset complete: {root}")
        return 0
    except (DatasetError, ConfigError, UnknownGameError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:  # noqa: BLE001 - e.g. a TeacherError, named in one line

        if isinstance(exc, TeacherError):
            print(f"error: {exc}", file=sys.stderr)
            return 2
        raise


if __name__ == "__main__":
    sys.exit(main())
