import contextlib
import os

import pytest
import torch

# 2-core CI machine: one torch thread per process keeps the cores from being oversubscribed.
torch.set_num_threads(1)
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("RAY_DEDUP_LOGS", "0")


# --------------------------------------------------------------------------- the fast tier
# ``make test-fast`` runs ``-m "not (ray or subprocess or slow)"``: every test that starts no
# Ray, runs no child process and trains no more than a few steps. A test that uses a fixture
# marked with ``starts_ray`` below is marked ``ray`` here; a test that starts a process
# (Ray's own included) without the ``ray`` or ``subprocess`` mark fails saying which mark
# it needs, so the fast tier cannot quietly grow a Ray start or a child process.

def starts_ray(fixture_function):
    """For a fixture that starts Ray or trains through it: every test using it is marked
    ``ray`` (put it under ``@pytest.fixture``)."""
    fixture_function.starts_ray = True
    return fixture_function


# programs a library runs for a fact about the machine, answered in milliseconds
_QUICK_PROGRAMS = {"uname", "git", "fc-list", "ldconfig", "nvidia-smi", "lscpu"}


def _uses_a_ray_fixture(item) -> bool:
    info = getattr(item, "_fixtureinfo", None)
    for defs in (info.name2fixturedefs.values() if info else ()):
        for fixturedef in defs:
            if getattr(fixturedef.func, "starts_ray", False):
                return True
    return False


def pytest_collection_modifyitems(config, items):
    """Tests using a ``starts_ray`` fixture are marked ``ray``; ``gpu``-marked tests need a
    CUDA device: without one they skip, saying "no GPU"."""
    for item in items:
        if not item.get_closest_marker("ray") and _uses_a_ray_fixture(item):
            item.add_marker(pytest.mark.ray)
    if torch.cuda.is_available():
        return
    no_gpu = pytest.mark.skip(reason="no GPU")
    for item in items:
        if item.get_closest_marker("gpu"):
            item.add_marker(no_gpu)


def _refuse_processes(item):
    """While ``item`` (marked neither ``ray`` nor ``subprocess``) sets up or runs, starting a
    process (``subprocess``, ``multiprocessing``) raises, and is remembered, so that a
    library that swallows the error still fails the test. Returns the undo."""
    import multiprocessing.process
    import subprocess

    started = item.stash.setdefault(_STARTED, [])
    real = subprocess.Popen._execute_child

    def refuse(self, args, executable, *rest, **kw):
        argv = [args] if isinstance(args, (str, bytes)) else list(args)
        program = os.path.basename(str(executable or argv[0]))
        if program in _QUICK_PROGRAMS:
            return real(self, args, executable, *rest, **kw)
        joined = " ".join(map(str, argv))
        mark = "ray" if ("ray" in program or "gcs_server" in joined or "raylet" in joined) else "subprocess"
        started.append(f"{item.nodeid} started {joined[:200]!r}: mark it {mark!r} (or keep it out of the fast tier)")
        raise RuntimeError(started[-1])

    def refuse_worker(process, *a, **kw):
        started.append(f"{item.nodeid} started a multiprocessing worker ({process.name}): mark it 'subprocess'")
        raise RuntimeError(started[-1])

    subprocess.Popen._execute_child = refuse
    real_worker, multiprocessing.process.BaseProcess.start = multiprocessing.process.BaseProcess.start, refuse_worker

    def undo():
        subprocess.Popen._execute_child = real
        multiprocessing.process.BaseProcess.start = real_worker
    return undo


_STARTED = pytest.StashKey[list]()


def _guarded(item):
    return not (item.get_closest_marker("ray") or item.get_closest_marker("subprocess"))


@contextlib.contextmanager
def _processes_refused(item):
    """Around one phase of a test: refuse starting processes unless it is marked for them."""
    undo = _refuse_processes(item) if _guarded(item) else None
    try:
        yield
    finally:
        if undo:
            undo()
    _fail_if_started(item)


@pytest.hookimpl(wrapper=True)
def pytest_runtest_setup(item):
    with _processes_refused(item):
        return (yield)


@pytest.hookimpl(wrapper=True)
def pytest_runtest_call(item):
    with _processes_refused(item):
        return (yield)


def _fail_if_started(item):
    if item.stash.get(_STARTED, None):
        pytest.fail("\n".join(item.stash[_STARTED]), pytrace=False)


@pytest.fixture
def minatar_settings():
    from byot_ray.config import MinAtarSettings
    return MinAtarSettings()


@pytest.fixture
def tiny_finetuner():
    """``make(seed=0, **learner_kw)``: a PPOFineTuner on MinAtar breakout (8 envs, horizon
    16, 2 updates of 4 minibatches); ``learner_kw`` (e.g. ``precision``, ``fused_adam``)
    reaches the learner as given, nothing when omitted."""
    def make(seed: int = 0, **learner_kw):
        from byot_ray.config import FinetuneConfig, MinAtarSettings, PPOConfig
        from byot_ray.envs import make_vec_env
        from byot_ray.learning.models import build_model
        from byot_ray.learning.ppo import PPOFineTuner

        env = make_vec_env("breakout", 8, MinAtarSettings(), seed=seed)
        torch.manual_seed(seed)
        model = build_model("minatar_cnn", env.spec.obs_shape, env.spec.num_actions)
        return PPOFineTuner(model, env, PPOConfig(horizon=16, minibatches=4),
                            FinetuneConfig(updates=2, buffer_rollouts=1), "breakout", 0, seed=seed, **learner_kw)
    return make


@pytest.fixture
def free_ports():
    """``free_ports(n)``: n distinct loopback ports nothing listens on. All n sockets are held
    open together while the ports are read, so the OS cannot hand the same port out twice
    (two ``bind(0)`` calls one after the other can, and did: Ray refused a head whose GCS
    and dashboard were given the same port)."""
    import socket

    def take(n: int) -> list[int]:
        with contextlib.ExitStack() as stack:
            socks = [stack.enter_context(socket.socket()) for _ in range(n)]
            for s in socks:
                s.bind(("127.0.0.1", 0))
            return [s.getsockname()[1] for s in socks]
    return take


_MLFLOW_TEMPLATE = None


def load_script(path, name: str):
    """A script of the repository (``benchmarks/...``) as the module ``name``, loaded once and
    registered, so that its dataclasses and NamedTuples can look their module up."""
    import importlib.util
    import sys
    from pathlib import Path

    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, Path(__file__).resolve().parent.parent / path)
        sys.modules[name] = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(sys.modules[name])
    return sys.modules[name]


def sqlite_store(path) -> str:
    """The URI of an MLflow SQLite store at ``path``, new as MLflow makes one. MLflow builds
    a new store by running all its schema migrations (~4 s on 2 cores, in every test that
    trained); here they run once per session and each new store is a copy of that empty
    one. An existing store is left as it is."""
    import shutil
    import tempfile
    from pathlib import Path

    global _MLFLOW_TEMPLATE
    path = Path(path)
    if _MLFLOW_TEMPLATE is None:
        import mlflow

        template = Path(tempfile.mkdtemp(prefix="byot-mlflow-template-")) / "mlflow.db"
        mlflow.tracking.MlflowClient(f"sqlite:///{template}").search_experiments()
        _MLFLOW_TEMPLATE = template
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(_MLFLOW_TEMPLATE, path)
    return f"sqlite:///{path}"


@pytest.fixture
def all_cores():
    """For a test that computes in this process alone (no Ray, no child process): torch may
    use every core for it (at most 4), as the suite's one-thread default wastes the rest."""
    before = torch.get_num_threads()
    torch.set_num_threads(max(1, min(4, os.cpu_count() or 1)))
    yield
    torch.set_num_threads(before)


@starts_ray
def _one_local_ray(env_vars: dict | None = None):
    import ray

    ray.init(address="local", num_cpus=2, include_dashboard=False, logging_level="ERROR",
             runtime_env={"env_vars": env_vars} if env_vars else None)
    try:
        yield
    finally:
        ray.shutdown()


# One local Ray for several runs: train() joins a Ray its process already started (as in a
# notebook) and leaves it as it found it; each run so saves starting and stopping one (~7 s).
module_ray = pytest.fixture(scope="module")(_one_local_ray)
one_ray = pytest.fixture(_one_local_ray)


def kill_the_distiller_once(when: str, before: str = "") -> str:
    """Python source for a driver script: ``BYOT.distill`` made to kill the central actor
    (``ray.kill``; Ray restarts it empty) the first time ``when`` (an expression of ``self``,
    the algorithm) holds, after running the statements ``before``, and to wait until Ray
    has restarted it, so that the distillation reaches the fresh actor and fails with
    StudentLost (a distiller still restarting fails with ActorUnavailableError instead)."""
    import textwrap

    return f"""
import sys, time
import ray
from byot_ray.algorithms.byot import BYOT

distill, killed = BYOT.distill, []

def distill_after_a_kill(self, final_batches):
    if not killed and {when}:
        killed.append(True)
{textwrap.indent(textwrap.dedent(before), " " * 8)}
        ray.kill(self.central, no_restart=False)  # Ray restarts it empty
        deadline = time.time() + 180
        while True:
            try:  # answered by the restarted process, which holds no student yet
                if not ray.get(self.central.__ray_call__.remote(lambda actor: actor.live)):
                    break
            except ray.exceptions.RayActorError:  # still restarting
                pass
            if time.time() > deadline:
                raise TimeoutError("the distiller was not restarted within 180 s")
            time.sleep(0.2)
        print("[test] the distiller was killed and restarted", flush=True)
    return distill(self, final_batches)

BYOT.distill = distill_after_a_kill
"""


def assert_spread_evaluation_is_the_evaluators(run_dir, evaluation: dict, role: str) -> None:
    """The last evaluation (eval.spread: each game played by its own per-game actor) gives
    exactly the scores of the run's final policies played here, one thread, by the
    evaluator's code."""
    from byot_ray.learning.evaluation import run_policies
    from byot_ray.runtime.evaluator import play_games

    cfg, games, policies = run_policies(run_dir)
    assert torch.get_num_threads() == 1  # conftest: as the run's evaluator on 2 cores
    for gid, g in enumerate(games):
        assert evaluation["games"][g]["played_by"] == f"{role}:{g}"
        here = play_games(cfg, policies[g], {g: gid}, cfg.seed, cfg.eval.episodes, "here")[g]
        for key in ("scores", "lengths", "score", "ci_low", "ci_high", "truncated"):
            assert here[key] == evaluation["games"][g][key], (g, key)
