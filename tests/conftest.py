import os

import pytest
import torch

# 2-core CI machine: one torch thread per process keeps the cores from being oversubscribed.
torch.set_num_threads(1)
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("RAY_DEDUP_LOGS", "0")


def pytest_collection_modifyitems(config, items):
    """``gpu``-marked tests need a CUDA device: without one they skip, saying "no GPU"."""
    if torch.cuda.is_available():
        return
    no_gpu = pytest.mark.skip(reason="no GPU")
    for item in items:
        if item.get_closest_marker("gpu"):
            item.add_marker(no_gpu)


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
        from byot_ray.models import build_model
        from byot_ray.ppo import PPOFineTuner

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
    import contextlib
    import socket

    def take(n: int) -> list[int]:
        with contextlib.ExitStack() as stack:
            socks = [stack.enter_context(socket.socket()) for _ in range(n)]
            for s in socks:
                s.bind(("127.0.0.1", 0))
            return [s.getsockname()[1] for s in socks]
    return take


_MLFLOW_TEMPLATE = None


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
    from byot_ray.evaluation import run_policies
    from byot_ray.runtime.evaluator import play_games

    cfg, games, policies = run_policies(run_dir)
    assert torch.get_num_threads() == 1  # conftest: as the run's evaluator on 2 cores
    for gid, g in enumerate(games):
        assert evaluation["games"][g]["played_by"] == f"{role}:{g}"
        here = play_games(cfg, policies[g], {g: gid}, cfg.seed, cfg.eval.episodes, "here")[g]
        for key in ("scores", "lengths", "score", "ci_low", "ci_high", "truncated"):
            assert here[key] == evaluation["games"][g][key], (g, key)
