"""cluster/ray-cluster.yaml and cluster/rayjob.yaml checked against the package: the
entrypoint module and config exist, the nodes they declare hold what ``plan_resources``
plans for configs/atari40.yaml, their object stores hold the final batches, the Ray
version is the one pyproject.toml allows, and Ray's token auth is on with no token
written in them. No Ray cluster needed; a few seconds."""

from __future__ import annotations

import importlib.util
import json
import os
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest
import yaml
from packaging.requirements import Requirement
from packaging.version import Version

from byot_ray import algorithms
from byot_ray.batches.final_batch import FinalBatch
from byot_ray.config import load_config
from byot_ray.envs.suites import resolve_games
from byot_ray.batches.schema import encode_final_batch
from byot_ray.batches.wire import bytes_per_transition
from byot_ray.runtime.planner import check_fits, leave_cpus, plan_resources

ROOT = Path(__file__).resolve().parents[1]
CLUSTER = ROOT / "cluster"
LAUNCHER, RAYJOB, README = CLUSTER / "ray-cluster.yaml", CLUSTER / "rayjob.yaml", CLUSTER / "README.md"
ATARI40 = ROOT / "configs" / "atari40.yaml"
GIB = 1024 ** 3

# AWS instance types the launcher file names: (vCPUs, GPUs, memory in GiB), from AWS's
# instance-type pages. Add a row when you EDIT an instance type.
INSTANCES = {"m6i.2xlarge": (8, 0, 32), "c6i.8xlarge": (32, 0, 64), "g5.4xlarge": (16, 1, 64)}


def _launcher() -> dict:
    return yaml.safe_load(LAUNCHER.read_text())


def _rayjob() -> dict:
    docs = [d for d in yaml.safe_load_all(RAYJOB.read_text()) if d]
    assert len(docs) == 1, "rayjob.yaml should hold only the RayJob (a Secret in it would hold the token)"
    return docs[0]


def _quantity(q: str | int) -> float:
    """A Kubernetes quantity ("64Gi", "8", "500m") as a number."""
    units = {"Ki": 1024, "Mi": 1024 ** 2, "Gi": GIB, "Ti": 1024 ** 4, "k": 1e3, "M": 1e6, "G": 1e9, "m": 1e-3}
    m = re.fullmatch(r"([0-9.]+)([A-Za-z]*)", str(q))
    assert m and m.group(2) in units | {"": 1}, f"unreadable quantity {q!r}"
    return float(m.group(1)) * (units[m.group(2)] if m.group(2) else 1)


# ----------------------------------------------------------------------------- node shapes


def _launcher_start_ray(cfg: dict) -> dict[str, str]:
    return {"head": " ".join(cfg["head_start_ray_commands"]), "worker": " ".join(cfg["worker_start_ray_commands"])}


def _flag(command: str, name: str) -> str | None:
    m = re.search(rf"--{name}[= ](\S+)", command)
    return m.group(1) if m else None


def launcher_nodes() -> list[dict]:
    """The nodes the launcher starts (min_workers of each type, the head first), as
    {"group", "CPU", "GPU", "memory", "object_store"}; counts checked against max_workers."""
    cfg = _launcher()
    start = _launcher_start_ray(cfg)
    nodes = []
    types = cfg["available_node_types"]
    order = [cfg["head_node_type"]] + [t for t in types if t != cfg["head_node_type"]]
    for name in order:
        t = types[name]
        instance = t["node_config"]["InstanceType"]
        assert instance in INSTANCES, f"{name}: add {instance}'s vCPUs, GPUs and memory to INSTANCES"
        vcpus, gpus, mem_gib = INSTANCES[instance]
        res = t.get("resources", {})
        is_head = name == cfg["head_node_type"]
        if not is_head:  # the head declares CPU 0 on purpose (the driver only)
            assert res.get("CPU") == vcpus, f"{name}: resources CPU {res.get('CPU')} but {instance} has {vcpus}"
        assert res.get("GPU", 0) == gpus, f"{name}: resources GPU {res.get('GPU', 0)} but {instance} has {gpus}"
        count = 1 if is_head else t["min_workers"]
        if not is_head:
            assert t["min_workers"] == t["max_workers"], (
                f"{name}: byot_ray plans from the nodes alive at start, so start them all "
                f"(min_workers {t['min_workers']} != max_workers {t['max_workers']})")
        store = _flag(start["head" if is_head else "worker"], "object-store-memory")
        default_store = 0.3 * mem_gib * GIB  # Ray's default: 30% of the node's memory
        for _ in range(count):
            nodes.append({"group": name, "CPU": float(res.get("CPU", 0)), "GPU": float(res.get("GPU", 0)),
                          "memory": mem_gib * GIB, "object_store": float(store) if store else default_store})
    assert sum(types[n]["max_workers"] for n in types if n != cfg["head_node_type"]) <= cfg["max_workers"]
    return nodes


def _shm_limit(spec: dict) -> float | None:
    container = spec["containers"][0]
    mounts = {m["name"] for m in container.get("volumeMounts", []) if m.get("mountPath") == "/dev/shm"}
    for v in spec.get("volumes", []):
        if v["name"] in mounts and v.get("emptyDir", {}).get("medium") == "Memory":
            return _quantity(v["emptyDir"]["sizeLimit"])
    return None


def rayjob_nodes() -> list[dict]:
    """The pods the RayJob starts (``replicas``; the head first), as launcher_nodes."""
    cluster = _rayjob()["spec"]["rayClusterSpec"]
    groups = [("head", cluster["headGroupSpec"], 1)]
    for g in cluster["workerGroupSpecs"]:
        assert g["minReplicas"] == g["replicas"] == g["maxReplicas"], (
            f"{g['groupName']}: byot_ray plans from the pods alive at start, so start them all "
            f"(minReplicas/replicas/maxReplicas {g['minReplicas']}/{g['replicas']}/{g['maxReplicas']})")
        groups.append((g["groupName"], g, g["replicas"]))
    nodes = []
    for name, g, count in groups:
        spec = g["template"]["spec"]
        res = spec["containers"][0]["resources"]
        assert res["requests"] == res["limits"], f"{name}: requests != limits (Ray sizes itself from the limits)"
        params = g.get("rayStartParams", {})
        cpus = _quantity(params.get("num-cpus", res["limits"]["cpu"]))
        gpus = _quantity(params.get("num-gpus", res["limits"].get("nvidia.com/gpu", 0)))
        memory = _quantity(res["limits"]["memory"])
        store = params.get("object-store-memory")
        shm = _shm_limit(spec)
        if store is not None:
            assert shm is not None and shm >= float(store), (
                f"{name}: object-store-memory {store} needs a memory-backed /dev/shm at least as big "
                f"(a pod's is 64 MB; Ray would fall back to disk)")
        for _ in range(count):
            nodes.append({"group": name, "CPU": cpus, "GPU": gpus, "memory": memory,
                          "object_store": float(store) if store else min(0.3 * memory, shm or 64 * 1024 ** 2)})
    return nodes


MANIFESTS = {"ray-cluster.yaml": (launcher_nodes, "gpu_distiller", "cpu_teacher"),
             "rayjob.yaml": (rayjob_nodes, "gpu-distiller", "cpu-teachers")}


# ----------------------------------------------------------------------------- Atari-40 volume


@pytest.fixture(scope="module")
def atari40() -> dict:
    """configs/atari40.yaml's games and the size of a final batch: Arrow bytes per
    transition from the codec itself, on incompressible frames (an upper bound: real
    frames' compressed stack heads are smaller), and full stacked states as decoded."""
    cfg = load_config(ATARI40)
    games = resolve_games(cfg.suite, cfg.games)
    s = cfg.envs.atari_train
    T, N, k = cfg.ppo.horizon, 2, s.stack_num
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, (T + k - 1, N, s.img_height, s.img_width), dtype=np.uint8)
    obs = np.stack([frames[t:t + k].transpose(1, 0, 2, 3) for t in range(T)])  # [T, N, k, H, W]
    A = 18 if s.full_action_space else 4
    batch = FinalBatch(games[0], 0, obs, rng.integers(0, A, (T, N)), np.zeros((T, N), np.float32),
                       np.zeros((T, N), bool), np.zeros((T, N), bool),
                       rng.standard_normal((T, N, A)).astype(np.float32), np.zeros((T, N), np.float32))
    per_game = cfg.envs.num_envs * cfg.ppo.horizon * cfg.finetune.buffer_rollouts
    bpt = bytes_per_transition(encode_final_batch(batch, frame_stack=k))
    return {"cfg": cfg, "games": games, "transitions_per_game": per_game, "bytes_per_transition": bpt,
            "batch_bytes": per_game * bpt, "state_bytes": k * s.img_height * s.img_width}


def test_atari40_volume_matches_spec(atari40: dict) -> None:
    # shared/SPEC.md section 4: 16,384 transitions a game, 28,224 B a stacked state,
    # 7,056 B a frame, ~4.6 GB per Atari-40 iteration de-duplicated
    assert len(atari40["games"]) == 40
    assert atari40["transitions_per_game"] == 16_384
    assert atari40["state_bytes"] == 28_224
    assert 7_056 <= atari40["bytes_per_transition"] <= 7_400
    assert 4.6e9 <= 40 * atari40["batch_bytes"] <= 4.9e9


# ----------------------------------------------------------------------------- tests


def test_cluster_yamls_parse() -> None:
    launcher = yaml.safe_load((ROOT / "cluster" / "ray-cluster.yaml").read_text())
    assert launcher["provider"]["type"] == "aws"
    types = launcher["available_node_types"]
    assert launcher["head_node_type"] in types
    assert any(t.get("resources", {}).get("GPU") for t in types.values())
    assert "--dashboard-host=127.0.0.1" in " ".join(launcher["head_start_ray_commands"])
    assert any("pip install" in c for c in launcher["setup_commands"])

    job = yaml.safe_load((ROOT / "cluster" / "rayjob.yaml").read_text())
    assert job["kind"] == "RayJob" and job["apiVersion"].startswith("ray.io/")
    assert "python -m byot_ray.main --config configs/atari40.yaml" in job["spec"]["entrypoint"]
    runtime_env = yaml.safe_load(job["spec"]["runtimeEnvYAML"])
    assert "working_dir" in runtime_env
    assert "MLFLOW_TRACKING_URI" in runtime_env["env_vars"]
    groups = job["spec"]["rayClusterSpec"]["workerGroupSpecs"]
    limits = [g["template"]["spec"]["containers"][0]["resources"]["limits"] for g in groups]
    assert any("nvidia.com/gpu" in lim for lim in limits)
    assert any("nvidia.com/gpu" not in lim for lim in limits)


def test_launcher_matches_the_installed_rays_schema() -> None:
    jsonschema = pytest.importorskip("jsonschema")
    import ray.autoscaler

    schema = json.loads((Path(ray.autoscaler.__file__).parent / "ray-schema.json").read_text())
    jsonschema.validate(_launcher(), schema)  # e.g. an unknown key, or auth_mode not token/disabled


def test_entrypoint_modules_exist() -> None:
    """Every ``python -m MODULE`` in the manifests (entrypoint, commands, comments) and in
    cluster/README.md imports from this environment."""
    job = _rayjob()
    assert re.match(r"python3? -m byot_ray\.main\b", job["spec"]["entrypoint"])
    found = set()
    for path in (LAUNCHER, RAYJOB, README):
        for module in re.findall(r"python3?\s+-m\s+([A-Za-z_][\w.]*)", path.read_text()):
            found.add(module)
            assert importlib.util.find_spec(module) is not None, f"{path.name}: no module {module!r}"
    assert "byot_ray.main" in found


def test_config_paths_exist() -> None:
    paths = {}
    for path in (LAUNCHER, RAYJOB, README):
        for name in re.findall(r"--config[= ]([^\s`'\"]+)", path.read_text()):
            paths[name] = path.name
    assert "configs/atari40.yaml" in paths
    for name, where in paths.items():
        p = Path(name)
        if p.is_absolute():  # in the image, e.g. /home/ray/byot_ray/configs/atari40.yaml
            assert "configs" in p.parts, f"{where}: {name} is not under the repository's configs/"
            p = Path(*p.parts[p.parts.index("configs"):])
        assert (ROOT / p).is_file(), f"{where}: --config {name} does not exist in the repository"
        load_config(ROOT / p)  # and it is a valid config


@pytest.mark.parametrize("manifest", MANIFESTS)
def test_nodes_hold_the_atari40_plan(manifest: str, atari40: dict) -> None:
    """Planned as the run plans it on the nodes the manifest starts: every one of the 40
    teachers placed, the distiller's GPU in the GPU group, each teacher node used, and the
    object stores and memory big enough for the final batches."""
    make_nodes, gpu_group, teacher_group = MANIFESTS[manifest]
    nodes = make_nodes()
    cfg, games = atari40["cfg"], atari40["games"]
    resources = [{k: n[k] for k in ("CPU", "GPU") if n[k]} for n in nodes]
    outside = algorithms.get(cfg.algo).cpus_outside_plan(cfg)
    usable = leave_cpus(resources, outside)
    plan = plan_resources(usable, len(games), cfg.runtime)
    used = check_fits(plan, usable)
    assert sum(u["teachers"] for u in used) == plan.num_teachers == 40

    assert plan.distiller.num_gpus == 1, f"the distiller gets {plan.distiller.num_gpus:g} GPU ({plan.describe()})"
    gpu_nodes = [i for i, u in enumerate(used) if u["GPU"] > 0]
    assert gpu_nodes and all(nodes[i]["group"] == gpu_group for i in gpu_nodes), (
        f"the plan's GPU use lands on {[nodes[i]['group'] for i in gpu_nodes]}, not {gpu_group}")
    assert plan.teacher.num_gpus == 0  # CPU teachers (the GPU group holds no teacher)
    for node, use in zip(nodes, used):
        if node["group"] == teacher_group:
            assert use["teachers"] >= 1, f"a {teacher_group} node holds no teacher: the plan needs fewer ({plan.describe()})"
        elif node["group"] == gpu_group:
            assert use["teachers"] == 0
    assert plan.teacher.num_cpus >= 1, plan.describe()

    batch, decoded = atari40["batch_bytes"], atari40["transitions_per_game"] * atari40["state_bytes"]
    for i in gpu_nodes:  # the distiller: ray.get of all 40 final batches, then full stacks decoded
        store, memory = nodes[i]["object_store"], nodes[i]["memory"]
        assert store >= len(games) * batch, (
            f"{gpu_group}: object store {store / 1e9:.2f} GB < {len(games)} final batches of {batch / 1e6:.0f} MB")
        assert memory >= store + len(games) * decoded, (
            f"{gpu_group}: memory {memory / GIB:.0f} GiB < object store + {len(games)} decoded batches "
            f"({(store + len(games) * decoded) / GIB:.1f} GiB)")
    for node, use in zip(nodes, used):
        if use["teachers"]:
            assert node["object_store"] >= use["teachers"] * batch, (
                f"{node['group']}: object store {node['object_store'] / 1e9:.2f} GB < its "
                f"{use['teachers']} teachers' final batches")


def test_both_manifests_give_the_same_plan(atari40: dict) -> None:
    """The RayJob is the launcher's layout on Kubernetes: the same teachers per node and
    CPUs per teacher (cluster/README.md's sizing table), whichever file one edits."""
    cfg, n = atari40["cfg"], len(atari40["games"])
    plans = {}
    for name, (make_nodes, _, _) in MANIFESTS.items():
        resources = [{k: node[k] for k in ("CPU", "GPU") if node[k]} for node in make_nodes()]
        plan = plan_resources(resources, n, cfg.runtime)
        per_node = sorted(u["teachers"] for u in check_fits(plan, resources) if u["teachers"])
        plans[name] = (plan.teacher.num_cpus, plan.teacher.num_gpus, plan.distiller.num_gpus, per_node)
    assert plans["ray-cluster.yaml"] == plans["rayjob.yaml"], plans


def _versions(text: str) -> list[str]:
    v = r"(\d+(?:\.\d+)+)"
    pats = [rf"ray\[[^\]]*\]=={v}", rf"\bray=={v}", rf"rayproject/ray:{v}", rf"byot-ray:ray-{v}",
            rf"rayVersion:\s*\"?{v}"]
    return [v for p in pats for v in re.findall(p, text)]


def test_ray_versions_within_pyproject() -> None:
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    (ray_req,) = [Requirement(d) for d in deps if Requirement(d).name == "ray"]
    launcher = _versions(LAUNCHER.read_text())
    rayjob = _versions(RAYJOB.read_text())
    assert any(re.search(r"ray\[[^\]]*\]==", c) for c in _launcher()["setup_commands"]), "setup_commands pin no Ray"
    job_version = _rayjob()["spec"]["rayClusterSpec"]["rayVersion"]
    assert job_version in rayjob
    images = [c["image"] for g in [_rayjob()["spec"]["rayClusterSpec"]["headGroupSpec"],
                                   *_rayjob()["spec"]["rayClusterSpec"]["workerGroupSpecs"]]
              for c in g["template"]["spec"]["containers"]]
    for image in images:
        assert _versions(image) == [job_version], f"image {image!r} does not carry rayVersion {job_version}"
    for name, found in (("ray-cluster.yaml", launcher), ("rayjob.yaml", rayjob),
                        ("README.md", _versions(README.read_text()))):
        assert found, f"{name}: no Ray version found"
        assert len(set(found)) == 1, f"{name}: several Ray versions {sorted(set(found))}"
        assert ray_req.specifier.contains(Version(found[0])), (
            f"{name}: Ray {found[0]} is outside pyproject.toml's {ray_req.specifier}")
    # KubeRay refuses authOptions token mode below Ray 2.52
    assert Version(job_version) >= Version("2.52.0")


def _launcher_auth_on(cfg: dict) -> bool:
    starts = [c for c in cfg["head_start_ray_commands"] + cfg["worker_start_ray_commands"] if "ray start" in c]
    return (cfg.get("auth_mode") == "token"
            and cfg.get("file_mounts", {}).get("~/.ray/auth_token") == "~/.ray/auth_token"
            and len(starts) == 2 and all("RAY_AUTH_MODE=token" in c for c in starts))


def _rayjob_containers(job: dict) -> list[dict]:
    cluster = job["spec"]["rayClusterSpec"]
    return [c for g in [cluster["headGroupSpec"], *cluster["workerGroupSpecs"]]
            for c in g["template"]["spec"]["containers"] + g["template"]["spec"].get("initContainers", [])]


def _rayjob_auth_on(job: dict) -> bool:
    auth = job["spec"]["rayClusterSpec"].get("authOptions") or {}
    envs = [e for c in _rayjob_containers(job) for e in c.get("env", [])]
    return (auth.get("mode") == "token" and not auth.get("enableK8sTokenAuth")
            and all(e.get("value") == "token" for e in envs if e["name"] == "RAY_AUTH_MODE"))


def test_token_auth_on_in_both() -> None:
    launcher = _launcher()
    assert _launcher_auth_on(launcher), "ray-cluster.yaml: auth_mode token, the token file mount and " \
                                        "RAY_AUTH_MODE=token in both ray start commands"
    assert "RAY_AUTH_MODE=disabled" not in LAUNCHER.read_text()
    job = _rayjob()
    assert _rayjob_auth_on(job), "rayjob.yaml: authOptions.mode token"
    secret = job["spec"]["rayClusterSpec"]["authOptions"].get("secretName")
    assert secret, "rayjob.yaml: authOptions.secretName names the Secret with the token"
    # how to make that Secret is written next to it and in the README, from a file
    for path in (RAYJOB, README):
        assert re.search(rf"kubectl create secret generic {re.escape(secret)} --from-file=auth_token=",
                         path.read_text()), f"{path.name}: no `kubectl create secret generic {secret}` command"


def _dashboard_hosts() -> dict[str, list[str]]:
    launcher = [h for c in _launcher_start_ray(_launcher()).values()
                for h in re.findall(r"--dashboard-host[= ](\S+)", c)]
    cluster = _rayjob()["spec"]["rayClusterSpec"]
    rayjob = [str(g.get("rayStartParams", {})["dashboard-host"])
              for g in [cluster["headGroupSpec"], *cluster["workerGroupSpecs"]]
              if "dashboard-host" in g.get("rayStartParams", {})]
    return {"ray-cluster.yaml": launcher, "rayjob.yaml": rayjob}


def test_dashboard_on_all_interfaces_only_with_auth() -> None:
    hosts = _dashboard_hosts()
    assert hosts["ray-cluster.yaml"] == ["127.0.0.1"]
    auth = {"ray-cluster.yaml": _launcher_auth_on(_launcher()), "rayjob.yaml": _rayjob_auth_on(_rayjob())}
    for name, found in hosts.items():
        for host in found:
            assert host in ("127.0.0.1", "localhost") or auth[name], (
                f"{name}: dashboard-host {host} without token auth")


def test_no_token_value_in_the_files() -> None:
    local = Path(os.environ.get("RAY_AUTH_TOKEN_PATH", Path.home() / ".ray" / "auth_token"))
    known = [t.strip() for t in (os.environ.get("RAY_AUTH_TOKEN"),
                                 local.read_text() if local.is_file() else None) if t and t.strip()]
    for path in (LAUNCHER, RAYJOB, README):
        text = path.read_text()
        for token in known:
            assert token not in text, f"{path.name} holds this machine's Ray token"
        # Ray's tokens are 64 hex digits; KubeRay's base64 of 32 random bytes
        assert not re.search(r"\b[0-9a-fA-F]{32,}\b", text), f"{path.name}: a hex token-like string"
        assert not re.search(r"[A-Za-z0-9+/]{40,}={0,2}", text), f"{path.name}: a base64 token-like string"
        literal = re.search(r"RAY_AUTH_TOKEN[=:]\s*[\"']?(?![$<{\"'(])[^\s\"']+", text)
        assert not literal, f"{path.name}: RAY_AUTH_TOKEN given a literal value ({literal.group(0)!r})"
        assert "--from-literal=auth_token" not in text, f"{path.name}: the Secret from a literal token"
    for c in _rayjob_containers(_rayjob()):
        for e in c.get("env", []):
            if e["name"] == "RAY_AUTH_TOKEN":
                assert "secretKeyRef" in e.get("valueFrom", {}), "RAY_AUTH_TOKEN not from a Secret"
