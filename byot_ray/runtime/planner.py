"""Plan each actor's CPUs, GPUs and torch threads from the cluster we are on.

Ray reserves logical resources: a plan that does not fit leaves actors pending for
ever. So the plan is checked against every node's resources first (first-fit
bin packing), and then reserved as one placement group with a deadline; either
failure raises :class:`PlacementError` saying what is short, within seconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from byot_ray.config import RuntimeConfig


class PlacementError(RuntimeError):
    """The cluster cannot hold the plan; the message names what is short."""


class NodeLost(PlacementError):
    """Nodes holding part of the run's placement group left and no node took their
    actors within ``runtime.node_wait_s``; the run stops, resumable from its checkpoint."""


class PhaseTimeout(RuntimeError):
    """Per-game calls that did not answer within ``runtime.phase_timeout_s`` while the
    placement group was whole (a hung call); the run stops, resumable from its checkpoint."""


@dataclass(frozen=True)
class ActorResources:
    num_cpus: float
    num_gpus: float
    torch_threads: int

    def bundle(self) -> dict[str, float]:
        b = {"CPU": self.num_cpus}
        if self.num_gpus:
            b["GPU"] = self.num_gpus
        return b


@dataclass
class Plan:
    teacher: ActorResources  # the smallest teacher (every teacher, unless sized per node)
    distiller: ActorResources
    evaluator: ActorResources
    num_teachers: int
    cluster_cpus: float
    cluster_gpus: float
    notes: list[str] = field(default_factory=list)
    per_teacher: list[ActorResources] | None = None  # teacher i's resources, when they differ

    @property
    def teachers(self) -> list[ActorResources]:
        """Teacher ``i``'s resources (bundle ``i`` of the placement group, game ``i``)."""
        return self.per_teacher or [self.teacher] * self.num_teachers

    def bundles(self) -> list[dict[str, float]]:
        """Teachers first, then the distiller, then the evaluator."""
        return [t.bundle() for t in self.teachers] + [self.distiller.bundle(), self.evaluator.bundle()]

    def describe(self) -> str:
        t, d, e = self.teacher, self.distiller, self.evaluator

        def span(values, unit):
            lo, hi = min(values), max(values)
            return f"{lo:g}{'' if lo == hi else f'-{hi:g}'}{unit}"

        ts = self.teachers
        return (f"{self.num_teachers} teachers x {span([x.num_cpus for x in ts], ' CPU')} + "
                f"{span([x.num_gpus for x in ts], ' GPU')} ({span([x.torch_threads for x in ts], '')} torch thread"
                f"{'s' if t.torch_threads > 1 else ''}), distiller {d.num_cpus:g} CPU + {d.num_gpus:g} GPU "
                f"({d.torch_threads} threads), evaluator {e.num_cpus:g} CPU; cluster "
                f"{self.cluster_cpus:g} CPU, {self.cluster_gpus:g} GPU")


def _round_down(x: float, step: float = 0.01) -> float:
    return math.floor(x / step + 1e-9) * step


def leave_cpus(node_resources: list[dict[str, float]], cpus: float) -> list[dict[str, float]]:
    """The nodes as the plan may use them, with ``cpus`` left unreserved on the node with
    the most CPUs (for tasks the run starts outside its placement group: Ray Data's)."""
    if cpus <= 0:
        return node_resources
    nodes = [dict(n) for n in node_resources]
    biggest = max(nodes, key=lambda n: n.get("CPU", 0.0), default=None)
    if biggest is None or biggest.get("CPU", 0.0) < cpus + 0.5:
        have = biggest.get("CPU", 0.0) if biggest else 0.0
        raise PlacementError(f"cluster too small: the run leaves {cpus:g} CPU to Ray Data's read tasks and "
                             f"needs at least 0.5 more on that node for its actors; the largest node has {have:g}")
    biggest["CPU"] -= cpus
    return nodes


def plan_resources(node_resources: list[dict[str, float]], num_teachers: int,
                   rt: RuntimeConfig) -> Plan:
    """A plan for ``num_teachers`` per-game actors, one central actor and one Evaluator.

    Auto values (0, or -1 for GPUs) share the cluster: on a large cluster every teacher
    gets a whole CPU (a machine's worth of envs per game); on a small one the CPUs are
    split into fractions. Fine-tuning and distillation alternate, so the distiller's
    torch threads may use the CPUs the teachers reserve while they wait.
    """
    if not node_resources:
        raise PlacementError("the Ray cluster has no alive nodes")
    cpus = sum(n.get("CPU", 0.0) for n in node_resources)
    gpus = sum(n.get("GPU", 0.0) for n in node_resources)
    max_node_cpus = max(n.get("CPU", 0.0) for n in node_resources)
    notes: list[str] = []

    small = cpus < num_teachers + 2
    d_cpus = rt.distiller_cpus or (1.0 if not small else _round_down(min(1.0, 0.25 * cpus)))
    e_cpus = rt.evaluator_cpus or (1.0 if not small else _round_down(min(1.0, 0.25 * cpus)))
    if rt.teacher_cpus:
        t_cpus = rt.teacher_cpus
    else:
        share = (cpus - d_cpus - e_cpus) / max(num_teachers, 1)
        t_cpus = _round_down(min(max(share, 0.0), max(1.0, math.floor(share))))
        if t_cpus < 0.01:
            raise PlacementError(
                f"cluster too small: {cpus:g} CPUs cannot hold {num_teachers} teachers plus a "
                f"distiller ({d_cpus:g} CPU) and an evaluator ({e_cpus:g} CPU); add CPUs or "
                f"run fewer games")
        if t_cpus >= 1:  # whole CPUs: as many as still let every teacher find a node
            while t_cpus > 1 and _teachers_per_node(node_resources, t_cpus, d_cpus + e_cpus, num_teachers) is None:
                t_cpus -= 1.0
        if t_cpus < 1:
            notes.append(f"{cpus:g} CPUs for {num_teachers} teachers: each reserves {t_cpus:g} CPU")
    # GPUs: the distiller gets a whole one when there are several, else a fifth of the
    # only one; the teachers share what is left (rollouts and PPO updates are the bulk of
    # the compute), at most one GPU each - when the GPU nodes have the CPUs to hold them.
    gpu_node_cpus = sum(n.get("CPU", 0.0) for n in node_resources if n.get("GPU", 0.0) > 0)
    teachers_fit_gpu_nodes = gpu_node_cpus + 1e-9 >= t_cpus * num_teachers + d_cpus
    gpu_nodes = [n for n in node_resources if n.get("GPU", 0.0) > 0]

    def teacher_gpu_share(d_gpus: float) -> float:
        """Every teacher the same bundle: the GPU share of the tightest GPU node, counting the
        teachers its CPUs hold and the distiller's part of its GPU (it goes to the first)."""
        if rt.teacher_gpus >= 0:
            return rt.teacher_gpus
        if gpus < 1 or not teachers_fit_gpu_nodes or gpus - d_gpus <= 0:
            return 0.0
        per_node = _teachers_per_node(gpu_nodes, t_cpus, d_cpus + e_cpus, num_teachers)
        if per_node is None:
            return 0.0
        shares = [(n["GPU"] - (d_gpus if i == 0 else 0.0)) / k
                  for i, (n, k) in enumerate(zip(gpu_nodes, per_node)) if k]
        return max(0.0, _round_down(min(1.0, min(shares)), 0.001))

    if rt.distiller_gpus >= 0:
        d_gpus = rt.distiller_gpus
    elif gpus < 1:
        d_gpus = 0.0
    elif gpus >= 2 or not teachers_fit_gpu_nodes or rt.teacher_gpus == 0:
        # a whole GPU for the distiller, unless the teachers then cannot have one on every
        # GPU node (one GPU per node: the distiller's node would hold no teacher)
        d_gpus = 1.0
        if teachers_fit_gpu_nodes and rt.teacher_gpus != 0 and teacher_gpu_share(1.0) == 0:
            d_gpus = 0.2
    else:
        d_gpus = 0.2
    t_gpus = teacher_gpu_share(d_gpus)
    if d_gpus < 1 and gpus >= 2:
        notes.append(f"the distiller takes {d_gpus:g} of a GPU so that every GPU node also holds teachers")
    if t_gpus:
        notes.append(f"teachers run on GPU ({t_gpus:g} GPU each)")
    threads = rt.torch_threads
    # On a small machine the phases alternate: while the teachers fine-tune, the CPUs the
    # distiller (and, between evaluations, the evaluator) reserve are idle, so the teachers'
    # threads share the node's CPUs among them (one teacher on 2 cores: 2 threads, not 1).
    t_threads = threads or max(1, math.floor(
        (min(max_node_cpus, cpus) / max(num_teachers, 1) if small else t_cpus) + 1e-6))
    if small and t_threads > max(1, math.floor(t_cpus + 1e-6)) and not threads:
        notes.append(f"teachers use {t_threads} torch threads each (the distiller's and "
                     "evaluator's CPUs are idle while they fine-tune)")
    teacher = ActorResources(t_cpus, t_gpus, t_threads)
    # the teachers wait while the distiller runs: its threads may use its node's CPUs
    d_node_cpus = max((n.get("CPU", 0.0) for n in node_resources if n.get("GPU", 0.0) + 1e-9 >= d_gpus),
                      default=max_node_cpus) if d_gpus else max_node_cpus  # a GPU distiller: a GPU node's
    d_threads = threads or max(1, math.floor(min(d_node_cpus, cpus) + 1e-6))
    distiller = ActorResources(d_cpus, d_gpus, d_threads)
    evaluator = ActorResources(e_cpus, 0.0, threads or max(1, math.floor(e_cpus)))
    plan = Plan(teacher, distiller, evaluator, num_teachers, cpus, gpus, notes)
    used = check_fits(plan, node_resources)
    if not small and not rt.teacher_cpus and t_cpus >= 1:
        sized = _teachers_sized_per_node(node_resources, num_teachers, d_cpus + e_cpus, d_gpus,
                                         rt.teacher_gpus if rt.teacher_gpus >= 0 else (None if t_gpus else 0.0),
                                         threads)
        if sized is not None and sum(x.num_cpus for x in sized) > t_cpus * num_teachers:
            wider = Plan(min(sized, key=lambda x: (x.num_cpus, x.num_gpus)), distiller, evaluator, num_teachers,
                         cpus, gpus, notes, per_teacher=sized)
            try:
                used, plan = check_fits(wider, node_resources), wider
                notes.append(f"teachers sized per node: {sum(x.num_cpus for x in sized):g} CPUs for "
                             f"{num_teachers} teachers instead of {t_cpus * num_teachers:g} with "
                             f"{t_cpus:g} each (each node's free CPUs split among its teachers)")
            except PlacementError:
                pass  # the equal plan places: keep it
    if len(node_resources) > 1 or gpus:  # the reasoning, printed at start with the plan
        reserved_cpu, reserved_gpu = sum(u["CPU"] for u in used), sum(u["GPU"] for u in used)
        notes.append(f"reserves {reserved_cpu:g} of {cpus:g} CPUs ({100 * reserved_cpu / cpus:.0f}%)"
                     + (f" and {reserved_gpu:g} of {gpus:g} GPUs" if gpus else "")
                     + "; teachers per node: " + " ".join(str(u["teachers"]) for u in used))
    return plan


def _teachers_sized_per_node(nodes: list[dict[str, float]], num_teachers: int, central_cpus: float,
                             d_gpus: float, teacher_gpus: float | None, threads: int) -> list[ActorResources] | None:
    """Whole-CPU teachers sized by the node they land on, so that a cluster whose nodes
    the teachers do not divide is still reserved whole: each teacher goes where one more
    would get the most whole CPUs (the distiller and evaluator keep ``central_cpus`` on
    the distiller's node, the first with its CPUs and GPU share), then each node's free CPUs are
    split among its teachers (the remainder one CPU more each). ``teacher_gpus`` None:
    teachers on a GPU node share what the distiller leaves of it, at most one each."""
    best = None
    for central, c in enumerate(nodes):  # the distiller's node: whichever leaves the teachers most
        if c.get("CPU", 0.0) + 1e-9 < central_cpus or c.get("GPU", 0.0) + 1e-9 < d_gpus:
            continue
        room = [n.get("CPU", 0.0) - (central_cpus if i == central else 0.0) for i, n in enumerate(nodes)]
        count = [0] * len(nodes)

        def one_more(i):  # whole CPUs each of node i's teachers would get with one more
            return math.floor(room[i] / (count[i] + 1) + 1e-9)

        for _ in range(num_teachers):
            i = max(range(len(nodes)), key=lambda i: (one_more(i), room[i], -i))
            if one_more(i) < 1:
                break
            count[i] += 1
        else:
            total = sum(math.floor(r + 1e-9) for r, k in zip(room, count) if k)
            if best is None or total > best[0]:
                best = (total, central, room, count)
    if best is None:
        return None
    _, central, room, count = best
    gpu = teacher_gpus
    if gpu is None:  # one share for all (the tightest GPU node's), so no bundle must find one node
        shares = [(n.get("GPU", 0.0) - (d_gpus if i == central else 0.0)) / k
                  for i, (n, k) in enumerate(zip(nodes, count)) if k and n.get("GPU", 0.0) > 0]
        gpu = _round_down(min(1.0, min(shares)), 0.001) if shares and min(shares) > 0 else 0.0
    out = []
    for i, (node, k) in enumerate(zip(nodes, count)):
        if k:
            base, extra = divmod(math.floor(room[i] + 1e-9), k)
            on_gpu = gpu if node.get("GPU", 0.0) > 0 or teacher_gpus else 0.0
            out += [ActorResources(float(base + (j < extra)), on_gpu, threads or base + (j < extra)) for j in range(k)]
    return out


def _teachers_per_node(nodes: list[dict[str, float]], t_cpus: float, central_cpus: float,
                       num_teachers: int) -> list[int] | None:
    """How many ``t_cpus`` teachers each node takes (the first keeps ``central_cpus`` for
    the distiller and evaluator), filled in node order up to ``num_teachers``; None if
    they do not all fit."""
    left, out = num_teachers, []
    for i, n in enumerate(nodes):
        room = n.get("CPU", 0.0) - (central_cpus if i == 0 else 0.0)
        k = min(left, max(0, math.floor(room / t_cpus + 1e-9))) if t_cpus > 0 else left
        out.append(k)
        left -= k
    return out if left <= 0 else None


def check_fits(plan: Plan, node_resources: list[dict[str, float]]) -> list[dict[str, float]]:
    """First-fit-decreasing packing of the plan's bundles onto the nodes; raises if any
    bundle finds no node, naming the resource that is short. Returns what each node
    would hold ({"CPU", "GPU", "teachers"} per node, in node order)."""
    free = [{"CPU": n.get("CPU", 0.0), "GPU": n.get("GPU", 0.0)} for n in node_resources]
    need_cpu = sum(b.get("CPU", 0.0) for b in plan.bundles())
    need_gpu = sum(b.get("GPU", 0.0) for b in plan.bundles())
    if need_cpu > plan.cluster_cpus + 1e-6 or need_gpu > plan.cluster_gpus + 1e-6:
        short = []
        if need_cpu > plan.cluster_cpus + 1e-6:
            short.append(f"{need_cpu:g} CPUs but the cluster has {plan.cluster_cpus:g} "
                         f"(short by {need_cpu - plan.cluster_cpus:g})")
        if need_gpu > plan.cluster_gpus + 1e-6:
            short.append(f"{need_gpu:g} GPUs but the cluster has {plan.cluster_gpus:g}")
        raise PlacementError(f"the plan ({plan.describe()}) needs " + " and ".join(short)
                             + "; lower runtime.teacher_cpus / distiller_cpus / evaluator_cpus "
                               "(0 = plan from the cluster), set runtime.distiller_gpus=0, or add nodes")
    used = [{"CPU": 0.0, "GPU": 0.0, "teachers": 0} for _ in node_resources]
    order = sorted(enumerate(plan.bundles()), key=lambda kv: (-kv[1].get("GPU", 0), -kv[1]["CPU"]))
    for i, bundle in order:
        for node, use in zip(free, used):
            if all(node.get(k, 0.0) + 1e-9 >= v for k, v in bundle.items()):
                for k, v in bundle.items():
                    node[k] -= v
                    use[k] += v
                use["teachers"] += int(i < plan.num_teachers)
                break
        else:
            role = "teacher" if i < plan.num_teachers else ("distiller" if i == plan.num_teachers else "evaluator")
            raise PlacementError(
                f"no node can hold the {role} ({bundle}); the plan ({plan.describe()}) does not "
                f"fit the nodes {[{k: v for k, v in n.items() if k in ('CPU', 'GPU')} for n in node_resources]}")
    return used


def reserve(plan: Plan, timeout_s: float):
    """Reserve the plan as a placement group, or raise PlacementError after ``timeout_s``."""
    import ray  # deferred: planning is pure arithmetic (tested without Ray); only reserving needs it
    from ray.util.placement_group import placement_group, remove_placement_group

    pg = placement_group(plan.bundles(), strategy="PACK", name="byot_ray")
    ready, _ = ray.wait([pg.ready()], timeout=timeout_s)
    if not ready:
        remove_placement_group(pg)
        raise PlacementError(f"the plan ({plan.describe()}) was not placed within {timeout_s:g} s: "
                             f"the cluster's free resources are {ray.available_resources()}")
    return pg


def reserve_plan(plan: Plan, timeout_s: float, say=print) -> tuple[object, Plan]:
    """Reserve ``plan``; a plan with teachers sized per node that Ray's packing does not
    place within a few seconds falls back to the plan with every teacher equal (its
    smallest), which places wherever the check did. Returns (placement group, plan used)."""
    if plan.per_teacher is None:
        return reserve(plan, timeout_s), plan
    try:
        return reserve(plan, min(timeout_s, 15.0)), plan
    except PlacementError:
        equal = replace(plan, per_teacher=None,
                        notes=[n for n in plan.notes if not n.startswith("teachers sized per node")])
        say(f"Ray did not place the teachers sized per node; every teacher takes {plan.teacher.num_cpus:g} CPU")
        return reserve(equal, timeout_s), equal
