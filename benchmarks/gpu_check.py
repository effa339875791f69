"""The GPU check: one command that shows where the CUDA path stands, within ten minutes on
one GPU with 16 cores, prepared to run in one go where a GPU is available only briefly.

    scripts/gpu_check.sh OUT_DIR            # on a GPU machine
    scripts/gpu_check.sh OUT_DIR --tiny     # every part at a check-it-runs size (CPU: ~80 s of 2 cores)

It writes ``OUT_DIR/gpu_check.json`` (every figure, one status per part) and
``OUT_DIR/gpu_check.log`` (every child's output), and keeps the rest under ``OUT_DIR/work``.
Each part runs in child processes under its own time limit, inside one overall budget, so
a hang (a Ray worker, a stuck CUDA call) ends that part and not the check; each part ends
as ``passed``, ``failed`` (with the error) or ``skipped`` (why), one line each:

* **environment**: the driver and CUDA version (``nvidia-smi``), the GPU's name and memory,
  the torch build and what it sees, the project's packages. A GPU with a torch that has no
  CUDA gets PyTorch's CUDA build from PyPI in a fresh venv (``--venv``; the rest of the
  packages still come from this Python), timed; where no index is reachable that install
  fails, is reported, and the GPU parts are skipped. ``--wheels DIR`` installs a folder of
  wheels first, for a machine whose Python lacks packages and reaches no index.
* **gpu_tests**: ``pytest -m gpu`` (``tests/test_gpu.py``): the distiller on ``cuda``
  against CPU in fp32 and bf16, teachers with fractional GPU shares from the planner on the
  real device, checkpoints moved between GPU and CPU.
* **main_run**: ``python -m byot_ray.main`` on 2 Atari games for two iterations with the
  planner's GPU shares (teachers and distiller on the GPU), ending with its results table
  and an MLflow run, which is read back.
* **throughput**: ``benchmarks/throughput.py --device cuda`` at fp32 and again at bf16: the
  env and env + inference limit, the CleanRL-recipe loop with our network and byot_ray's
  iteration on 1 and 4 games side by side, their ratios, and the GPU's utilisation
  sampled by ``nvidia-smi`` during each case.

Without an NVIDIA GPU the parts that need CUDA say ``skipped: no GPU``; with ``--tiny``
the others run on CPU at a tiny size (``tests/test_gpu_check.py`` runs it so in the suite).
The check itself imports only the standard library, so a broken environment is reported
rather than fatal; what needs torch, Ray or MLflow runs in the children.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import re
import shutil
import signal
import statistics
import subprocess
import sys
import threading
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PARTS = ("environment", "gpu_tests", "main_run", "throughput")
MIN_PART_S = 20.0  # a part with less time than this left in the budget is skipped
PRECISIONS = ("fp32", "bf16")
GAMES = ("Breakout", "Qbert")  # short games with an untrained policy: the final evaluation stays short

# import name -> distribution name: what the parts need (``probe`` reports each one's version)
PACKAGES = {"torch": "torch", "numpy": "numpy", "yaml": "PyYAML", "ray": "ray", "envpool": "envpool",
            "gymnasium": "gymnasium", "minatar": "MinAtar", "pyarrow": "pyarrow", "mlflow": "mlflow",
            "scipy": "scipy", "tqdm": "tqdm", "matplotlib": "matplotlib", "pytest": "pytest",
            "pytest_timeout": "pytest-timeout"}
RUN_NEEDS = ("torch", "numpy", "yaml", "ray", "envpool", "gymnasium", "pyarrow", "mlflow", "scipy", "tqdm")
NEEDS = {"gpu_tests": ("torch", "numpy", "yaml", "pytest"), "main_run": RUN_NEEDS,
         "throughput": RUN_NEEDS + ("matplotlib",)}

# How big each part runs, and for how long at most. ``gpu``: sized for one GPU and 16 cores,
# every part well inside its limit, the limits together within the 600 s budget (a CUDA
# torch install apart: when one is needed the later parts share what it leaves). ``tiny``: a
# check that every code path runs (~80 s of CPU on 2 cores), with limits for a slow, busy
# machine: tiny is about code paths, not timings. ``throughput_runs``: throughput.py's
# sub-runs as (name, precision, its --parts, limit s). On the GPU the peer (the limit, the
# CleanRL loops) and byot_ray run apart, so that a case that runs long costs its own sub-run
# only; tiny keeps one per precision (each starts a Ray, most of a tiny sub-run's time).
SIZES = {
    "gpu": {
        "budget_s": 600.0,
        "limits": {"environment": 45, "install_torch": 300, "gpu_tests": 90, "main_run": 130},
        "main": ["envs.num_envs=32", "finetune.updates=4", "distill.steps=20", "eval.episodes=8",
                 "envs.eval_num_envs=8"],
        "throughput": ["--atari-games", "1", "4", "--num-envs", "32", "--atari-updates", "4", "--repeats", "2"],
        "throughput_runs": (("fp32_peer", "fp32", ("limit", "cleanrl"), 70), ("fp32_byot", "fp32", ("byot",), 100),
                            ("bf16_peer", "bf16", ("cleanrl",), 60), ("bf16_byot", "bf16", ("byot",), 100)),
    },
    "tiny": {
        "budget_s": 840.0,
        "limits": {"environment": 60, "install_torch": 300, "gpu_tests": 90, "main_run": 300},
        "main": ["envs.num_envs=4", "ppo.horizon=16", "finetune.updates=1", "distill.steps=2", "eval.episodes=2",
                 "envs.eval_num_envs=2", "ppo.epochs=1", "ppo.minibatches=1", "envs.atari_eval.max_episode_steps=50"],
        "throughput": ["--tiny", "--atari-games", "1"],
        "throughput_runs": (("fp32", "fp32", ("limit", "cleanrl", "byot"), 300),
                            ("bf16", "bf16", ("cleanrl", "byot"), 300)),
    },
}


# --------------------------------------------------------------------------- part results


def passed(summary: str, **details) -> dict:
    return {"status": "passed", "summary": summary, **details}


def failed(error: str, **details) -> dict:
    return {"status": "failed", "error": error, **details}


def skipped(reason: str, **details) -> dict:
    return {"status": "skipped", "reason": reason, **details}


def status_line(name: str, part: dict) -> str:
    """``main_run: passed: ...`` / ``gpu_tests: skipped: no GPU``: one line per part."""
    why = part.get("summary") or part.get("error") or part.get("reason") or ""
    return f"{name}: {part['status']}" + (f": {why}" if why else "")


def last_error(lines: list[str], limit: int = 400) -> str:
    """The line that says what went wrong in a child's output: its last exception line
    (``SomethingError: ...``), else its last non-empty line."""
    text = [ln.strip() for ln in lines if ln.strip()]
    errors = [ln for ln in text if re.match(r"^([\w.]+(Error|Exception|Exit)|byot_ray: |FAILED |ERROR )", ln)]
    line = (errors or text or ["(no output)"])[-1]
    return line[:limit]


# --------------------------------------------------------------------------- children


@dataclass
class Child:
    returncode: int | None
    lines: list[str]
    seconds: float
    timed_out: bool
    stamped: list[tuple[float, str]] = field(default_factory=list)  # (time.monotonic(), line)

    @property
    def ok(self) -> bool:
        return self.returncode == 0 and not self.timed_out

    def error(self, limit_s: float) -> str:
        if self.timed_out:
            return f"timed out after {limit_s:.0f} s (the part's limit); last output: {last_error(self.lines, 200)}"
        return f"exit {self.returncode}: {last_error(self.lines)}"


def run_child(cmd: list[str], timeout: float, log, tag: str, env: dict | None = None) -> Child:
    """``cmd`` in its own process group, its output appended to the log line by line; past
    ``timeout`` seconds the whole group is ended (SIGTERM, then SIGKILL), so nothing it
    started (Ray's processes among them) outlives the part."""
    log.write(f"[{tag}] $ {' '.join(cmd)}\n")
    log.flush()
    start = time.monotonic()
    try:
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                text=True, errors="replace", env=env, cwd=ROOT, start_new_session=True)
    except OSError as exc:
        return Child(None, [f"{type(exc).__name__}: {exc}"], 0.0, False)
    stamped: list[tuple[float, str]] = []

    def read():
        for line in proc.stdout:
            stamped.append((time.monotonic(), line.rstrip("\n")))
            log.write(f"[{tag}] {line}")
            log.flush()

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    timed_out = False
    try:
        proc.wait(timeout=max(timeout, 1.0))
    except subprocess.TimeoutExpired:
        timed_out = True
    _end_group(proc)
    reader.join(timeout=10)  # a grandchild that kept the pipe open must not hold the check
    return Child(None if timed_out else proc.returncode, [s for _, s in stamped], time.monotonic() - start,
                 timed_out, stamped)


def _end_group(proc: subprocess.Popen) -> None:
    """End what is left of the child's process group (the child itself, if still running)."""
    for sig, wait in ((signal.SIGTERM, 10), (signal.SIGKILL, 5)):
        try:
            os.killpg(proc.pid, sig)
        except (ProcessLookupError, PermissionError):
            break
        try:
            proc.wait(timeout=wait)
        except subprocess.TimeoutExpired:
            continue
        if sig == signal.SIGTERM:  # the leader is gone; give the rest of its group a moment
            time.sleep(0.5)


def child_json(child: Child, marker: str = "JSON ") -> dict | None:
    """The last ``JSON {...}`` line a probe child printed."""
    for line in reversed(child.lines):
        if line.startswith(marker):
            return json.loads(line[len(marker):])
    return None


# --------------------------------------------------------------------------- GPU sampling


class GpuSampler:
    """``nvidia-smi`` read every ``period_ms`` in the background: (time, utilisation %,
    memory used MiB) of GPU 0, stamped on arrival. Without nvidia-smi it samples nothing."""

    def __init__(self, period_ms: int = 250):
        self.samples: list[tuple[float, float, float]] = []
        self.proc = None
        if shutil.which("nvidia-smi") is None:
            return
        self.proc = subprocess.Popen(
            ["nvidia-smi", "-i", "0", "--query-gpu=utilization.gpu,memory.used", "--format=csv,noheader,nounits",
             "-lms", str(period_ms)], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
            start_new_session=True)
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self):
        for line in self.proc.stdout:
            try:
                util, mem = (float(x) for x in line.split(","))
            except ValueError:
                continue
            self.samples.append((time.monotonic(), util, mem))

    def stop(self) -> list[tuple[float, float, float]]:
        if self.proc is not None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
        return list(self.samples)


def utilisation(samples: list[tuple[float, float, float]], start: float = float("-inf"),
                end: float = float("inf")) -> dict:
    """GPU utilisation (mean, median, max %) and peak memory (MiB) of the samples in
    ``[start, end)``; nulls where there are none (no GPU, or a case shorter than a sample)."""
    inside = [(u, m) for t, u, m in samples if start <= t < end]
    if not inside:
        return {"samples": 0, "util_mean": None, "util_median": None, "util_max": None, "memory_max_mib": None}
    util = [u for u, _ in inside]
    return {"samples": len(inside), "util_mean": round(statistics.fmean(util), 1),
            "util_median": statistics.median(util), "util_max": max(util),
            "memory_max_mib": max(m for _, m in inside)}


CASE_LINE = re.compile(r"^\[throughput\s+\d+s\] (.+)$")


def case_utilisation(stamped: list[tuple[float, str]], samples: list[tuple[float, float, float]],
                     end: float) -> list[dict]:
    """The GPU's utilisation per throughput case: each case runs from its ``[throughput Ns]
    <case>`` line to the next one (the last until ``end``)."""
    starts = [(t, m.group(1)) for t, line in stamped if (m := CASE_LINE.match(line))]
    out = []
    for i, (t, case) in enumerate(starts):
        stop = starts[i + 1][0] if i + 1 < len(starts) else end
        out.append({"case": case, "seconds": round(stop - t, 1), **utilisation(samples, t, stop)})
    return out


# --------------------------------------------------------------------------- the check


@dataclass
class Check:
    out: Path
    tiny: bool
    budget_s: float
    log: object
    python: str = sys.executable
    deadline: float = 0.0
    gpu: bool = False  # an NVIDIA GPU is there (nvidia-smi lists one)
    cuda: bool = False  # and the parts' torch can use it
    facts: dict = field(default_factory=dict)
    extra_path: list[str] = field(default_factory=list)  # --wheels' target, first on PYTHONPATH

    @property
    def work(self) -> Path:
        return self.out / "work"

    @property
    def device(self) -> str:
        return "cuda" if self.cuda else "cpu"

    @property
    def size(self) -> dict:
        return SIZES["tiny" if self.tiny else "gpu"]

    @property
    def limits(self) -> dict:
        return self.size["limits"]

    def env(self) -> dict:
        """The children's environment: this repository importable (no install needed), output
        unbuffered (the log and the case timings read it as it comes)."""
        path = [*self.extra_path, str(ROOT)] + ([os.environ["PYTHONPATH"]] if os.environ.get("PYTHONPATH") else [])
        return dict(os.environ, PYTHONPATH=os.pathsep.join(path), PYTHONUNBUFFERED="1")

    def say(self, text: str) -> None:
        stamp = datetime.datetime.now().strftime("%H:%M:%S")
        print(f"[gpu_check {stamp}] {text}", flush=True)
        self.log.write(f"[gpu_check {stamp}] {text}\n")
        self.log.flush()

    def time_for(self, limit: float) -> float:
        """A part's time limit: its own, or what is left of the budget if that is less."""
        return min(limit, self.deadline - time.monotonic())

    def missing(self, part: str) -> list[str]:
        have = self.facts.get("packages", {})
        return [PACKAGES[p] for p in NEEDS[part] if have.get(p) is None]

    def child(self, cmd: list[str], limit: float, tag: str) -> Child:
        return run_child(cmd, limit, self.log, tag, self.env())


def probe() -> dict:
    """Run by the parts' Python (``--probe``): its version and site-packages, each package's
    version (None: missing), and the torch build and what it sees of the GPU, with one small
    product computed on it."""
    import importlib.metadata
    import importlib.util
    import sysconfig

    def version(name: str) -> str | None:
        if importlib.util.find_spec(name) is None:
            return None
        try:
            return importlib.metadata.version(PACKAGES[name])
        except importlib.metadata.PackageNotFoundError:
            return "unknown"

    facts = {"python": platform.python_version(), "executable": sys.executable,
             "site_packages": sorted({sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]}),
             "packages": {name: version(name) for name in PACKAGES}}
    try:
        import torch
    except Exception as exc:  # noqa: BLE001 - a broken torch is a finding, not a crash
        facts["torch"] = {"error": f"{type(exc).__name__}: {exc}"}
        return facts
    t = {"version": torch.__version__, "cuda_build": torch.version.cuda, "cuda_available": torch.cuda.is_available()}
    if t["cuda_available"]:
        try:
            props = torch.cuda.get_device_properties(0)
            t.update(device_count=torch.cuda.device_count(), name=props.name,
                     memory_gib=round(props.total_memory / 2**30, 1), capability=f"{props.major}.{props.minor}",
                     multiprocessors=props.multi_processor_count, bf16=torch.cuda.is_bf16_supported(),
                     cudnn=torch.backends.cudnn.version(), tf32_convolutions=torch.backends.cudnn.allow_tf32,
                     tf32_matmul=torch.backends.cuda.matmul.allow_tf32)
            x = torch.ones(64, 64, device="cuda")
            t["product_ok"] = float((x @ x).sum().item()) == 64.0 ** 3
        except Exception as exc:  # noqa: BLE001 - e.g. a build without kernels for this GPU
            t.update(product_ok=False, cuda_error=f"{type(exc).__name__}: {str(exc)[:300]}")
    facts["torch"] = t
    return facts


def nvidia_smi() -> dict | None:
    """Driver, CUDA version and each GPU's name and memory, from ``nvidia-smi``; None when
    there is no NVIDIA GPU (no nvidia-smi, or it lists none)."""
    if shutil.which("nvidia-smi") is None:
        return None
    try:
        q = subprocess.run(["nvidia-smi", "--query-gpu=name,memory.total,driver_version", "--format=csv,noheader,nounits"],
                           capture_output=True, text=True, timeout=30)
        head = subprocess.run(["nvidia-smi"], capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired):
        return None
    gpus = [dict(zip(("name", "memory_mib", "driver"), (x.strip() for x in line.split(","))))
            for line in q.stdout.splitlines() if line.count(",") == 2]
    if q.returncode != 0 or not gpus:
        return None
    cuda = re.search(r"CUDA Version:\s*([\d.]+)", head.stdout)
    return {"driver": gpus[0]["driver"], "cuda": cuda.group(1) if cuda else None, "gpus": gpus}


def install_cuda_torch(check: Check, venv: Path, torch_version: str | None, limit: float) -> dict:
    """A fresh venv at ``venv`` with PyTorch's CUDA build from PyPI (its Linux wheels are the
    CUDA ones), made by this Python's pip, that sees this Python's other packages through a
    ``.pth`` file (ray, envpool, mlflow... are not installed twice). The same torch version
    as now where there is one. Honours pip's own settings (``PIP_INDEX_URL``...). Returns
    the step's result; on success ``python`` is the venv's interpreter."""
    start = time.monotonic()
    spec = f"torch=={torch_version.split('+')[0]}" if torch_version else "torch>=2.6,<3"
    steps = {"python -m venv": [check.python, "-m", "venv", "--clear", "--without-pip", str(venv)],
             f"pip install {spec}": [check.python, "-m", "pip", "--python", str(venv / "bin" / "python"), "install",
                                     "--no-input", "--disable-pip-version-check", "--timeout", "15", "--retries", "1",
                                     spec]}
    for label, cmd in steps.items():
        child = check.child(cmd, limit - (time.monotonic() - start), "install_torch")
        if not child.ok:
            return failed(f"{label}: {child.error(limit)}", seconds=round(time.monotonic() - start, 1), spec=spec)
    vpy = str(venv / "bin" / "python")
    site = subprocess.run([vpy, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                          capture_output=True, text=True, timeout=60).stdout.strip()
    parent = check.facts.get("site_packages", [])
    (Path(site) / "byot_parent_packages.pth").write_text("".join(f"{p}\n" for p in parent))
    return passed(f"{spec} installed in {time.monotonic() - start:.0f} s", seconds=round(time.monotonic() - start, 1),
                  spec=spec, python=vpy)


def install_wheels(check: Check, wheels: Path, limit: float) -> dict:
    """``--wheels DIR``: every wheel in DIR into ``work/site`` (no index, no dependency
    resolution: DIR must hold what is missing), first on the children's PYTHONPATH."""
    files = sorted(str(p) for p in wheels.glob("*.whl"))
    if not files:
        return failed(f"--wheels {wheels}: no .whl files there")
    target = check.work / "site"
    child = check.child([check.python, "-m", "pip", "install", "--no-index", "--no-deps", "--no-compile",
                         "--disable-pip-version-check", "--upgrade", "--target", str(target), *files],
                        limit, "install_wheels")
    if not child.ok:
        return failed(child.error(limit), wheels=len(files))
    check.extra_path.append(str(target))
    return passed(f"{len(files)} wheels in {child.seconds:.0f} s", seconds=round(child.seconds, 1), wheels=len(files))


def run_probe(check: Check) -> dict | None:
    child = check.child([check.python, str(Path(__file__).resolve()), "--probe"],
                        check.time_for(check.limits["environment"]), "probe")
    return child_json(child) if child.ok else {"error": child.error(check.limits["environment"])}


def part_environment(check: Check, venv: Path, wheels: Path | None) -> dict:
    smi = nvidia_smi()
    check.gpu = smi is not None
    details: dict = {"nvidia_smi": smi, "machine": {"cpu": _cpu_name(), "cores": os.cpu_count(),
                                                    "platform": platform.platform()}}
    if wheels is not None:
        details["wheels"] = install_wheels(check, wheels, check.time_for(check.limits["install_torch"]))
    facts = run_probe(check)
    if "error" in facts:
        return failed(f"{check.python} could not report its packages: {facts['error']}", **details)
    check.facts = facts
    details.update(python=facts["python"], executable=facts["executable"], packages=facts["packages"],
                   torch=facts["torch"])
    torch_facts = facts["torch"]
    if "error" in torch_facts and not check.gpu:
        return failed(f"torch does not import: {torch_facts['error']}", **details)
    if not check.gpu:
        return skipped("no GPU", **details)
    if not torch_facts.get("cuda_available"):
        why = ("torch does not import" if "error" in torch_facts else
               f"torch {torch_facts['version']} has no CUDA" if not torch_facts["cuda_build"] else
               f"torch {torch_facts['version']} (CUDA {torch_facts['cuda_build']}) sees no GPU")
        check.say(f"{why}: installing PyTorch's CUDA build into {venv}")
        install = install_cuda_torch(check, venv, torch_facts.get("version"), check.time_for(check.limits["install_torch"]))
        details["install_torch"] = install
        if install["status"] != "passed":
            return failed(f"{why}, and installing the CUDA build failed: {install['error']}", **details)
        check.python = install["python"]
        facts = run_probe(check)
        if "error" in facts or not facts["torch"].get("cuda_available"):
            return failed(f"{why}; the CUDA build installed in {venv} still sees no GPU: "
                          f"{facts.get('error') or facts['torch']}", **details)
        check.facts = facts
        details.update(executable=facts["executable"], packages=facts["packages"], torch=facts["torch"])
    t = check.facts["torch"]
    check.cuda = bool(t.get("product_ok"))
    if not check.cuda:
        return failed(f"torch {t['version']} sees {t.get('name')} but cannot compute on it: "
                      f"{t.get('cuda_error', 'a 64x64 product came out wrong')}", **details)
    missing = [PACKAGES[p] for p in PACKAGES if check.facts["packages"].get(p) is None]
    return passed(f"{t['name']} ({t['memory_gib']} GiB, compute {t['capability']}), driver {smi['driver']}, "
                  f"CUDA {smi['cuda']}, torch {t['version']} (CUDA {t['cuda_build']})"
                  + (f"; missing: {', '.join(missing)}" if missing else "")
                  + (f"; CUDA torch installed in {details['install_torch']['seconds']:.0f} s"
                     if "install_torch" in details else ""), **details)


def _cpu_name() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            return next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        return platform.processor() or "unknown"


def cannot_run(check: Check, part: str) -> dict | None:
    """Why ``part`` cannot run here, or None: no GPU (unless ``--tiny`` and the part runs on
    CPU), a torch without CUDA, missing packages, or no time left in the budget."""
    if not check.gpu and (part == "gpu_tests" or not check.tiny):
        return skipped("no GPU" + ("" if part == "gpu_tests" else " (--tiny runs it on CPU at a check-it-runs size)"))
    if check.gpu and not check.cuda:
        return skipped("torch cannot use the GPU (see environment)")
    missing = check.missing(part)
    if missing:
        return skipped(f"missing packages: {', '.join(missing)}")
    if check.time_for(float("inf")) < MIN_PART_S:
        return skipped(f"no time left in the {check.budget_s:.0f} s budget")
    return None


def part_gpu_tests(check: Check) -> dict:
    why = cannot_run(check, "gpu_tests")
    if why:
        return why
    xml = check.work / "gpu_tests.xml"
    limit = check.time_for(check.limits["gpu_tests"])
    cmd = [check.python, "-m", "pytest", "-m", "gpu", "tests/test_gpu.py", "-q", "-rs", "-p", "no:cacheprovider",
           "-o", "addopts=", f"--junitxml={xml}"]
    if check.facts["packages"].get("pytest_timeout"):
        cmd += ["--timeout", str(max(10, int(limit) - 15))]
    child = check.child(cmd, limit, "gpu_tests")
    tests = junit_cases(xml) if xml.exists() else []
    counts = {k: sum(t["outcome"] == k for t in tests) for k in ("passed", "failed", "skipped")}
    details = {"seconds": round(child.seconds, 1), "counts": counts, "tests": tests}
    if not child.ok or counts["failed"]:
        bad = [f"{t['name']}: {t['message']}" for t in tests if t["outcome"] == "failed"]
        return failed("; ".join(bad)[:600] if bad else child.error(limit), **details)
    if not counts["passed"]:
        return skipped("every gpu test skipped: " + "; ".join(sorted({t["message"] for t in tests})), **details)
    reasons = sorted({t["message"] for t in tests if t["outcome"] == "skipped"})
    return passed(f"{counts['passed']} passed" + (f", {counts['skipped']} skipped ({'; '.join(reasons)})"
                                                  if counts["skipped"] else "") + f" in {child.seconds:.0f} s",
                  **details)


def junit_cases(path: Path) -> list[dict]:
    """Each test of a pytest JUnit XML file: name, outcome, seconds, and the failure or skip
    message's first line."""
    out = []
    for case in ET.parse(path).getroot().iter("testcase"):
        outcome, message = "passed", ""
        for tag in ("failure", "error", "skipped"):
            node = case.find(tag)
            if node is not None:
                outcome = "skipped" if tag == "skipped" else "failed"
                message = (node.get("message") or node.text or "").strip().splitlines()[0:1]
                message = message[0][:300] if message else ""
                break
        out.append({"name": case.get("name"), "outcome": outcome, "seconds": float(case.get("time") or 0.0),
                    "message": message})
    return out


PLAN_TEACHER_GPU = re.compile(r"teachers? x [\d.\-]+ CPU \+ ([\d.]+)(?:-[\d.]+)? GPU")
PLAN_DISTILLER_GPU = re.compile(r"distiller [\d.]+ CPU \+ ([\d.]+) GPU")


def plan_gpus(plan: str) -> tuple[float, float] | None:
    """(GPU share of the smallest teacher, the distiller's) from a plan as the run prints it
    (``Plan.describe``), or None if the text is not one."""
    t, d = PLAN_TEACHER_GPU.search(plan), PLAN_DISTILLER_GPU.search(plan)
    return (float(t.group(1)), float(d.group(1))) if t and d else None


def results_table(lines: list[str]) -> list[str]:
    """The results table a run ends with: the lines after ``results after ...`` up to the
    first blank one."""
    for i, line in enumerate(lines):
        if "results after" in line:
            table = []
            for row in lines[i + 1:]:
                if not row.strip():
                    break
                table.append(row)
            return table
    return []


def read_mlflow_run(uri: str, run_id: str) -> dict:
    """Run by the parts' Python (``--read-mlflow``): the run's status, plan tag, latest
    ``perf/`` and ``eval/`` metrics and how many metric keys it logged."""
    import mlflow

    run = mlflow.tracking.MlflowClient(uri).get_run(run_id)
    metrics = run.data.metrics
    return {"run_id": run_id, "status": run.info.status, "experiment_id": run.info.experiment_id,
            "plan": run.data.tags.get("plan"), "metric_keys": len(metrics),
            "perf": {k: v for k, v in sorted(metrics.items()) if k.startswith("perf/") and k.count("/") == 1},
            "eval": {k: v for k, v in sorted(metrics.items()) if k.startswith("eval/") and k.count("/") == 1}}


def part_main_run(check: Check) -> dict:
    why = cannot_run(check, "main_run")
    if why:
        return why
    uri = os.environ.get("MLFLOW_TRACKING_URI") or f"sqlite:///{check.work / 'mlflow.db'}"
    overrides = [f"games=[{', '.join(GAMES)}]", "max_iterations=2", "eval.greedy=false", "mlflow.report=false",
                 "checkpoint.every_iterations=1", "checkpoint.resume=false", f"output_dir={check.work / 'runs'}",
                 f"mlflow.tracking_uri={uri}", "mlflow.experiment=byot_ray_gpu_check",
                 *check.size["main"]]
    if check.cuda:  # the planner's shares, said explicitly: teachers and distiller on the GPU
        overrides += ["runtime.teacher_gpus=-1", "runtime.distiller_gpus=-1"]
    limit = check.time_for(check.limits["main_run"])
    sampler = GpuSampler()
    child = check.child([check.python, "-m", "byot_ray.main", "--config", "configs/atari40.yaml", "--no-progress",
                         *overrides], limit, "main_run")
    samples = sampler.stop()
    details = {"seconds": round(child.seconds, 1), "command": "python -m byot_ray.main --config configs/atari40.yaml "
               + " ".join(overrides), "gpu_utilisation": utilisation(samples)}
    if not child.ok:
        return failed(child.error(limit), **details)
    table = results_table(child.lines)
    found = [m.group(1) for line in child.lines if (m := re.search(r"MLflow run (\w+) at ", line))]
    details["results_table"] = table
    if not table or not found:
        return failed("the run ended without " + ("its results table" if not table else "naming its MLflow run"),
                      **details)
    reader = check.child([check.python, str(Path(__file__).resolve()), "--read-mlflow", uri, found[-1]], 60,
                         "main_run")
    run = child_json(reader)
    if run is None:
        return failed(f"MLflow run {found[-1]} could not be read: {reader.error(60)}", **details)
    details["mlflow"] = run
    if run["status"] != "FINISHED" or not run["perf"]:
        return failed(f"MLflow run {found[-1]} is {run['status']} with {len(run['perf'])} perf metrics", **details)
    shares = plan_gpus(run["plan"] or "")
    details["gpu_shares"] = None if shares is None else {"teacher": shares[0], "distiller": shares[1]}
    if check.cuda and (shares is None or min(shares) <= 0):
        return failed(f"the plan put {'no teacher' if shares and not shares[0] else 'no distiller'} on the GPU: "
                      f"{run['plan']}", **details)
    it = run["perf"].get("perf/iteration_s")
    return passed(f"{len(GAMES)} games x 2 iterations in {child.seconds:.0f} s"
                  + (f" (last iteration {it:.1f} s)" if it else "") + f", plan: {run['plan']}; "
                  f"MLflow run {found[-1]} with {run['metric_keys']} metrics", **details)


def throughput_summary(runs: dict[str, dict]) -> dict:
    """The figures the check is for, from throughput.py's JSON sections per precision
    (``limit``, ``cleanrl``, ``byot``; gathered from its sub-runs): byot_ray's iteration over
    the CleanRL-recipe loop with the same network on the same cores, per number of games
    (as ``throughput.ratios`` computes it), bf16 over fp32 for each side, byot_ray's rollout
    over the env + inference limit, and the steps/s behind them. A side that did not run
    gives no ratio."""
    out: dict = {"byot_vs_cleanrl": {}, "bf16_over_fp32": {}, "rollout_vs_limit": {},
                 "env_steps_per_s": {"byot": {}, "cleanrl": {}}}
    limit = runs.get("fp32", {}).get("limit", {})
    if limit:
        out["env_steps_per_s"]["limit"] = {k: v["env_steps_per_s"] for k, v in limit.items()}
    for precision, res in runs.items():
        atari = res.get("byot", {}).get("atari", {})
        byot = {n: r["iteration_env_steps_per_s"] for n, r in atari.items()}
        peer = res.get("cleanrl", {})
        loops = {"1": peer["ours"]["env_steps_per_s"]} if "ours" in peer else {}
        loops.update({n: r["aggregate_env_steps_per_s"] for n, r in peer.get("side_by_side", {}).items()})
        out["env_steps_per_s"]["byot"][precision], out["env_steps_per_s"]["cleanrl"][precision] = byot, loops
        out["byot_vs_cleanrl"][precision] = {n: byot[n] / loops[n] for n in byot if loops.get(n)}
        if "1" in atari and "env_inference" in limit:
            out["rollout_vs_limit"][precision] = (atari["1"]["rollout_env_steps_per_s_per_game"]
                                                  / limit["env_inference"]["env_steps_per_s"])
    for side in ("byot", "cleanrl"):
        fp32, bf16 = (out["env_steps_per_s"][side].get(p, {}) for p in PRECISIONS)
        out["bf16_over_fp32"][side] = {n: bf16[n] / fp32[n] for n in fp32 if n in bf16 and fp32[n]}
    return out


def part_throughput(check: Check) -> dict:
    why = cannot_run(check, "throughput")
    if why:
        return why
    merged: dict[str, dict] = {p: {} for p in PRECISIONS}
    sub = {}
    for name, precision, parts, limit_s in check.size["throughput_runs"]:
        limit = check.time_for(limit_s)
        if limit < MIN_PART_S:
            sub[name] = skipped(f"no time left in the {check.budget_s:.0f} s budget")
            continue
        out = check.work / f"throughput_{name}.json"
        cmd = [check.python, "benchmarks/throughput.py", "--device", check.device, "--precision", precision,
               "--parts", *parts, "--minatar-games", "--num-envs-sweep", "--no-eval-on", *check.size["throughput"],
               "--out", str(out), "--plot", str(out.with_suffix(".png"))]
        sampler = GpuSampler()
        child = check.child(cmd, limit, f"throughput_{name}")
        samples = sampler.stop()
        details = {"seconds": round(child.seconds, 1), "gpu_utilisation": case_utilisation(
            child.stamped, samples, time.monotonic()), "command": "python " + " ".join(cmd[1:])}
        if not child.ok or not out.exists():
            sub[name] = failed(child.error(limit), **details)
            continue
        result = json.loads(out.read_text())
        merged[precision].update({k: result[k] for k in parts if k in result})
        sub[name] = passed(f"{child.seconds:.0f} s", result=result, **details)
    summary = throughput_summary({p: r for p, r in merged.items() if r})
    details = {"runs": sub, **summary}
    bad = {n: s for n, s in sub.items() if s["status"] != "passed"}
    if bad:
        return failed("; ".join(f"{n}: {s.get('error') or s.get('reason')}" for n, s in bad.items()), **details)
    ratios = ", ".join(f"{p} " + " ".join(f"{n} game{'s' * (n != '1')} {r:.2f}x" for n, r in sorted(
        summary["byot_vs_cleanrl"][p].items(), key=lambda kv: int(kv[0]))) for p in PRECISIONS)
    return passed(f"byot_ray over the CleanRL loop: {ratios}", **details)


# --------------------------------------------------------------------------- main


def device_name(check: Check, environment: dict) -> str:
    """What the check ran on, in words: the GPU torch used, or why there was none."""
    if check.cuda:
        return check.facts["torch"]["name"]
    if check.gpu:
        return f"{environment['nvidia_smi']['gpus'][0]['name']} (not usable by torch: see environment)"
    return "cpu (no GPU)"


def run_check(out: Path, tiny: bool = False, budget_s: float | None = None, venv: Path | None = None,
              wheels: Path | None = None) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    started = datetime.datetime.now().astimezone()
    budget_s = budget_s or SIZES["tiny" if tiny else "gpu"]["budget_s"]
    with open(out / "gpu_check.log", "w") as log:
        check = Check(out=out, tiny=tiny, budget_s=budget_s, log=log)
        check.deadline = time.monotonic() + budget_s
        check.work.mkdir(exist_ok=True)
        check.say(f"GPU check into {out} ({'tiny' if tiny else 'full'} size, {budget_s:.0f} s budget)")
        steps = {"environment": lambda: part_environment(check, venv or ROOT / ".venv-cuda", wheels),
                 "gpu_tests": lambda: part_gpu_tests(check), "main_run": lambda: part_main_run(check),
                 "throughput": lambda: part_throughput(check)}
        parts = {}
        for name in PARTS:
            check.say(f"{name} ...")
            t = time.monotonic()
            try:
                parts[name] = steps[name]()
            except Exception as exc:  # noqa: BLE001 - one part's bug must not lose the others' results
                parts[name] = failed(f"the check itself failed: {type(exc).__name__}: {exc}")
            parts[name].setdefault("seconds", round(time.monotonic() - t, 1))
            check.say(status_line(name, parts[name]))
        result = {
            "format": 1, "command": f"scripts/gpu_check.sh {out}" + (" --tiny" if tiny else ""),
            "started_at": started.isoformat(timespec="seconds"),
            "wall_s": round((datetime.datetime.now().astimezone() - started).total_seconds(), 1),
            "budget_s": budget_s, "tiny": tiny,
            "device": device_name(check, parts["environment"]),
            "status": "failed" if any(p["status"] == "failed" for p in parts.values()) else "passed",
            "lines": [status_line(n, parts[n]) for n in PARTS],
            "parts": parts,
        }
        (out / "gpu_check.json").write_text(json.dumps(result, indent=1) + "\n")
        check.say(f"wrote {out / 'gpu_check.json'}: " + ("no part failed" if result["status"] == "passed"
                                                         else "some part failed"))
    return result


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="scripts/gpu_check.sh OUT_DIR", description=__doc__.split("\n\n")[0])
    p.add_argument("--out", help="folder for gpu_check.json, gpu_check.log and work/")
    p.add_argument("--tiny", action="store_true", help="every part at a check-it-runs size (on CPU too)")
    p.add_argument("--budget-s", type=float, help="the whole check's time limit (default 600 s; --tiny: 840 s)")
    p.add_argument("--venv", type=Path, help="where to install PyTorch's CUDA build if needed (default .venv-cuda)")
    p.add_argument("--wheels", type=Path, help="a folder of wheels to install first (no index needed)")
    p.add_argument("--probe", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--read-mlflow", nargs=2, metavar=("URI", "RUN_ID"), help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if not (args.probe or args.read_mlflow) and not args.out:
        p.error("--out OUT_DIR is required")
    if args.budget_s is not None and args.budget_s <= 0:
        p.error(f"--budget-s: expected a number of seconds > 0, got {args.budget_s:g}")
    if args.wheels is not None and not args.wheels.is_dir():
        p.error(f"--wheels: {str(args.wheels)!r} is not a folder")
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.probe:
        print("JSON " + json.dumps(probe()), flush=True)
        return 0
    if args.read_mlflow:
        print("JSON " + json.dumps(read_mlflow_run(*args.read_mlflow)), flush=True)
        return 0
    res = run_check(Path(args.out).resolve(), args.tiny, args.budget_s, args.venv, args.wheels)
    print("\n".join(res["lines"]))
    return 1 if res["status"] == "failed" else 0


if __name__ == "__main__":
    sys.exit(main())
