"""Bench layer: the benchmark suites -- what is measured, as deterministic lists of tasks.

Three suites, each a function of a :class:`SuiteSpec` that returns *waves* of :class:`Task`
(a wave is run to the end before the next one starts):

* ``openloop`` -- one horizon solve (7)-(14) per (problem, method, solver, variant, horizon,
  instance): cost, optimality gap to the exact optimum of the same variant, solve time. One wave.
* ``closedloop`` -- a closed loop of ``steps`` steps per (problem, controller, variant, horizon,
  instance): closed-loop cost, its gap to the exact RHOptC, steps to settle, per-step solve
  times, SVD fallback rate. One wave.
* ``scaling`` -- solve time against N for each method, one wave per horizon, so that a method
  that hit the per-solve time limit at N is recorded as 'skipped' at every larger N.

A fourth suite, ``peers`` (:mod:`.peers`), times native models of other tools (DAQP's branch
and bound, gurobipy) and CVXPY + each MIQP solver against ``bnb`` on the same problems, each
answer checked against the exact reference; it is not part of ``--suite all``.

The problems are those of :data:`hybridmpc.examples.PROBLEMS` (:mod:`.problems`: variants and
sampled instances); the method configurations come from :mod:`.configs`.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, replace

from ..errors import ModelError
from .configs import SOLVER_SWEEP, MethodConfig, available_methods, check_solver, parse_methods, pip_hint  # noqa: F401
from .problems import (  # noqa: F401
    LEGACY_PROBLEM,
    PAPER,
    VARIANTS,
    Instance,
    is_backlash,
    make_problem,
    n_sequences,
    problem_names,
    sample_instances,
    u_argument,
    variants_of,
)

__all__ = [
    "EPS", "SETTLE_TOL", "VARIANTS", "SUITES", "EXTRA_SUITES", "SEQUENCE_CAP", "LEGACY_FORMULATION",
    "LEGACY_PROBLEM", "MethodConfig", "Instance", "Task", "SuiteSpec", "make_problem", "sample_instances",
    "available_methods", "parse_methods", "default_spec", "plan_suite", "run_order", "reference_task",
    "SOLVER_SWEEP",
    "check_solver", "pip_hint",
]

#: Denominator floor of the relative gap: ``gap = (cost - exact_cost) / max(|exact_cost|, EPS)``.
EPS = 1e-9
#: Relative gap within which an exact answer agrees with the reference (the library's cross-checks).
AGREE_TOL = 1e-6
#: Output band of the settling time: settled at step k when ``|y_j| <= SETTLE_TOL`` for all j >= k
#: (``y`` the backlash plant's output; ``max_i |x_i|`` on the other problems).
SETTLE_TOL = 1e-2
#: Suite names, in the order ``--suite all`` runs them.
SUITES = ("openloop", "closedloop", "scaling")
#: Suites run only when named (``--suite peers``).
EXTRA_SUITES = ("peers",)
#: Methods that visit every mode sequence (:attr:`hybridmpc.methods.Method.exhaustive`) are skipped
#: when the variant has more sequences than this (3^8 = 6561: the exact problem up to N = 8, the
#: restricted one up to N = 12).
SEQUENCE_CAP = 3 ** 8
#: The MLD formulation of 'miqp' rows written before the ``formulation`` column existed.
LEGACY_FORMULATION = "bigm"


@dataclass(frozen=True)
class Task:
    """One unit of work; everything a worker needs, picklable.

    Attributes
    ----------
    suite : a name of :data:`SUITES` or :data:`EXTRA_SUITES`.
    kind : 'solve' (one horizon solve), 'closedloop' (one simulation), 'peer' (a native model of
        the peers suite), 'ref-solve' / 'ref-closedloop' (the exact reference of an instance), or
        'skip' (a row written without running anything).
    method, solver, solver_arg, formulation : the :class:`MethodConfig`.
    variant : 'exact' or 'restricted' ('none' for the linear baseline).
    horizon, instance, seed : the problem size and the initial condition.
    x0, u : the initial condition itself (:class:`Instance`: ``u`` is ``u_{-1}``, one entry per
        input, empty without a rate limit).
    steps : closed-loop length (0 for open-loop suites).
    time_limit : per-solve limit in seconds (None: none).
    controller : closed-loop controller kind ('rhoptc', 'svd', 'rh', 'linear'); '' otherwise.
    message : why a 'skip' task is skipped.
    repeat : timed solves of a 'solve' task (see :data:`REPEAT_BUDGET_S`); the row keeps the median time.
    problem : a name of :data:`hybridmpc.examples.PROBLEMS`.
    """

    suite: str
    kind: str
    method: str
    solver: str
    solver_arg: str | None
    variant: str
    horizon: int
    instance: int
    seed: int
    x0: tuple[float, ...]
    u: tuple[float, ...]
    steps: int = 0
    time_limit: float | None = None
    controller: str = ""
    message: str = ""
    formulation: str = ""
    repeat: int = 1
    problem: str = PAPER

    @property
    def u_prev(self) -> float | tuple[float, ...] | None:
        """``u_{-1}`` as :meth:`HorizonProblem.solve` takes it (see :attr:`Instance.u_prev`)."""
        return u_argument(self.u)

    @property
    def config(self) -> str:
        """Human-readable configuration, shown by the progress bar."""
        ctrl = f"{self.controller}:" if self.controller and self.controller != self.method else ""
        form = f":{self.formulation}" if self.formulation else ""
        return (f"{self.suite} {self.problem} {ctrl}{self.method}/{self.solver}{form} {self.variant} "
                f"N={self.horizon} #{self.instance}")


@dataclass(frozen=True)
class SuiteSpec:
    """Settings of one suite.

    Attributes
    ----------
    name : a name of :data:`SUITES` or :data:`EXTRA_SUITES`.
    horizons, instances, variants, methods : the grid (variants a problem does not have are left
        out for it: :func:`~hybridmpc.bench.problems.variants_of`).
    seed : seed of the sampled instances.
    steps : closed-loop length (closedloop only).
    time_limit : per-solve time limit in seconds (scaling; None elsewhere unless given).
    sequence_cap : :data:`SEQUENCE_CAP`.
    repeat : timed solves per open-loop instance (median kept; see :data:`REPEAT_BUDGET_S`).
    problems : names of :data:`hybridmpc.examples.PROBLEMS` (default: the paper's).
    """

    name: str
    horizons: tuple[int, ...]
    instances: int
    variants: tuple[str, ...] = VARIANTS
    methods: tuple[MethodConfig, ...] = ()
    seed: int = 0
    steps: int = 0
    time_limit: float | None = None
    sequence_cap: int = SEQUENCE_CAP
    include_linear: bool = True
    repeat: int = 1
    problems: tuple[str, ...] = (PAPER,)


# ----------------------------------------------------------------------------------------------
# specs
# ----------------------------------------------------------------------------------------------
#: Repeats of a timed solve (``repeat`` > 1) stop once this many seconds are spent on the instance:
#: sub-millisecond solves get every repeat (their single timings are at the mercy of a shared
#: machine), solves of a second or more get one.
REPEAT_BUDGET_S = 0.05

#: Default grids: ``(horizons, instances, steps, time_limit)`` for full and quick runs.
_DEFAULTS = {
    "openloop": {"full": ((2, 3, 4, 5, 6, 7, 8), 10, 0, None), "quick": ((2, 3), 2, 0, None)},
    "closedloop": {"full": ((5,), 5, 40, None), "quick": ((3,), 1, 10, None)},
    "scaling": {"full": ((2, 3, 4, 5, 6, 7, 8, 10, 12, 14, 16, 20), 3, 0, 10.0), "quick": ((2, 3, 4), 1, 0, 5.0)},
    "peers": {"full": ((5, 10), 20, 0, 10.0), "quick": ((3,), 2, 0, 10.0)},
}


def default_spec(name: str, *, quick: bool = False, horizons: Sequence[int] | None = None,
                 instances: int | None = None, methods: Iterable[str] | None = None,
                 variants: Sequence[str] | None = None, seed: int = 0, steps: int | None = None,
                 time_limit: float | None = None, sequence_cap: int | None = None, repeat: int | None = None,
                 problems: Iterable[str] | None = None) -> SuiteSpec:
    """The :class:`SuiteSpec` of a suite, with any field overridden.

    Parameters
    ----------
    name : {'openloop', 'closedloop', 'scaling', 'peers'}
    quick : bool
        The small grid used by ``--quick`` (all suites together in well under a minute).
    horizons, instances, methods, variants, seed, steps, time_limit, sequence_cap
        Overrides; ``methods`` as ``--methods`` tokens (see :func:`parse_methods`; for 'peers'
        :func:`hybridmpc.bench.peers.parse_peers`). 'peers' runs the variant 'exact' unless
        ``variants`` says otherwise.
    repeat : int, optional
        Timed solves per open-loop instance, at most; the row's times are their median. Repeats
        stop once :data:`REPEAT_BUDGET_S` seconds are spent, so only fast solves are repeated.
        Default 1 (:data:`hybridmpc.bench.peers.REPEAT` within :data:`~hybridmpc.bench.peers.BUDGET_S`
        for 'peers').
    problems : iterable of str, optional
        Names of :data:`hybridmpc.examples.PROBLEMS`, or 'all'. Default: the paper's
        (:data:`~hybridmpc.bench.problems.DEFAULT_PROBLEMS`); with ``quick``,
        :data:`~hybridmpc.bench.problems.QUICK_PROBLEMS`.

    Raises
    ------
    ModelError
        For any bad value, before any work: an unknown suite, problem, method or solver; a
        variant no selected problem has, or a selected problem without any of the variants.
    """
    if name not in SUITES + EXTRA_SUITES:
        raise ModelError(f"suite: expected one of {SUITES + EXTRA_SUITES} or 'all', got {name!r}")
    h, n, T, tl = _DEFAULTS[name]["quick" if quick else "full"]
    if horizons is not None:
        h = tuple(int(v) for v in horizons)
        if not h or any(v < 1 for v in h):
            raise ModelError(f"horizons: expected positive integers, got {list(horizons)}")
    names = problem_names(problems, quick)
    if variants is not None:
        bad = [v for v in variants if v not in VARIANTS]
        if bad or not variants:
            raise ModelError(f"variants: expected some of {VARIANTS}, got {list(variants)}")
        lacking = [p for p in names if not set(variants) & set(variants_of(p))]
        if lacking:
            raise ModelError(f"variants: {', '.join(lacking)} {'has' if len(lacking) == 1 else 'have'} only the "
                             f"variant 'exact' ('restricted' is the paper's 2^N set of {PAPER}); got "
                             f"{list(variants)}")
    if name == "peers":
        from .peers import REPEAT, parse_peers

        configs, linear = parse_peers(methods, quick), False
        repeat = REPEAT if repeat is None else repeat
        variants = ("exact",) if variants is None else variants
    else:
        configs, linear = parse_methods(methods, quick)
        repeat = 1 if repeat is None else repeat
    if time_limit is not None and time_limit <= 0:
        raise ModelError(f"time_limit: expected a positive number of seconds, got {time_limit!r}")
    if isinstance(repeat, bool) or not isinstance(repeat, int) or repeat < 1:
        raise ModelError(f"repeat: expected a positive integer, got {repeat!r}")
    spec = SuiteSpec(
        name=name, horizons=tuple(sorted(set(h))), instances=n if instances is None else int(instances),
        variants=tuple(variants) if variants is not None else VARIANTS, methods=tuple(configs),
        seed=int(seed), steps=(T if steps is None else int(steps)) if name == "closedloop" else 0,
        time_limit=tl if time_limit is None else float(time_limit),
        sequence_cap=SEQUENCE_CAP if sequence_cap is None else int(sequence_cap), include_linear=linear,
        repeat=repeat, problems=names,
    )
    if spec.instances < 1:
        raise ModelError(f"instances: expected a positive integer, got {spec.instances}")
    if name == "closedloop" and spec.steps < 1:
        raise ModelError(f"steps: expected a positive integer, got {spec.steps}")
    return spec


# ----------------------------------------------------------------------------------------------
# plans
# ----------------------------------------------------------------------------------------------
def task_for(spec: SuiteSpec, kind: str, cfg: MethodConfig, problem: str, variant: str, N: int, inst: Instance,
             **kw) -> Task:
    """The :class:`Task` of one configuration, problem, variant, horizon and instance of ``spec``."""
    return Task(suite=spec.name, kind=kind, method=cfg.method, solver=cfg.solver, solver_arg=cfg.solver_arg,
                variant=variant, horizon=int(N), instance=inst.index, seed=spec.seed, x0=inst.x0,
                u=inst.u, steps=spec.steps, time_limit=kw.pop("time_limit", spec.time_limit),
                formulation=cfg.formulation, repeat=spec.repeat, problem=problem, **kw)


def capped(spec: SuiteSpec, cfg: MethodConfig, problem: str, variant: str, N: int) -> str:
    """Why an exhaustive method is not run on this problem, variant and horizon ('' when it is)."""
    from ..methods import REGISTRY

    n_seq = n_sequences(problem, variant, N)
    record = REGISTRY.get(cfg.method)
    if record is not None and record.exhaustive and n_seq > spec.sequence_cap:
        what = f"the {variant} problem" if problem == PAPER else f"{problem}"
        return (f"skipped: {cfg.method} visits all {n_seq} mode sequences of {what} "
                f"(> sequence cap {spec.sequence_cap})")
    return ""


def problem_variants(spec: SuiteSpec, problem: str) -> list[str]:
    """The variants of ``spec`` that ``problem`` has, in the spec's order."""
    return [v for v in spec.variants if v in variants_of(problem)]


def _open_tasks(spec: SuiteSpec, problem: str, N: int, instances: list[Instance]) -> list[Task]:
    out = []
    for variant in problem_variants(spec, problem):
        for cfg in spec.methods:
            for inst in instances:
                msg = capped(spec, cfg, problem, variant, N)
                out.append(task_for(spec, "skip" if msg else "solve", cfg, problem, variant, N, inst, message=msg))
    return out


def _closed_tasks(spec: SuiteSpec, problem: str, N: int, instances: list[Instance]) -> list[Task]:
    from ..methods import EXACT_METHODS

    out = []
    for variant in problem_variants(spec, problem):
        for cfg in spec.methods:
            if cfg.method in EXACT_METHODS:
                ctrl = "rhoptc"
            elif cfg.method == "svd":  # the SVD Algorithm's Lyapunov logic is the backlash's
                ctrl = "svd" if is_backlash(problem) and _have_svd_controller() else "rh"
            else:
                ctrl = "rh"
            for inst in instances:
                msg = capped(spec, cfg, problem, variant, N)
                out.append(task_for(spec, "skip" if msg else "closedloop", cfg, problem, variant, N, inst,
                                    controller=ctrl, message=msg))
    if spec.include_linear and is_backlash(problem):  # the plant without its backlash: the paper's only
        cfg = MethodConfig("linear", "clarabel", None)
        out += [task_for(spec, "closedloop", cfg, problem, "none", N, inst, controller="linear")
                for inst in instances]
    return out


def _peer_tasks(spec: SuiteSpec, problem: str, N: int, instances: list[Instance]) -> list[Task]:
    """The peers suite's tasks of one problem and horizon: 'peer' for the native peers
    (:data:`hybridmpc.bench.peers.PEERS`), 'solve' for hybridmpc's methods, 'skip' where one
    cannot run (gurobipy not installed or without a licence; the sequence cap)."""
    from .peers import PEERS, gurobi_unavailable

    gurobi = gurobi_unavailable() if any(c.method == "gurobipy" for c in spec.methods) else ""
    out = []
    for variant in problem_variants(spec, problem):
        for cfg in spec.methods:
            msg = gurobi if cfg.method == "gurobipy" else capped(spec, cfg, problem, variant, N)
            kind = "skip" if msg else "peer" if cfg.method in PEERS else "solve"
            out += [task_for(spec, kind, cfg, problem, variant, N, inst, message=msg) for inst in instances]
    return out


def _have_svd_controller() -> bool:
    try:
        from ..svd_control import SVDController  # noqa: F401
    except ImportError:
        return False
    return True


def plan_suite(spec: SuiteSpec) -> list[list[Task]]:
    """The waves of tasks of a suite, in their canonical (CSV) order.

    ``openloop``, ``closedloop`` and ``peers`` are one wave each (problem by problem, then by
    horizon); ``scaling`` has one wave per horizon (every problem in it), so the runner can skip
    larger horizons of a method that reached the time limit.
    """
    instances = {p: sample_instances(spec.instances, spec.seed, p) for p in spec.problems}
    if spec.name == "openloop":
        return [[t for p in spec.problems for N in spec.horizons for t in _open_tasks(spec, p, N, instances[p])]]
    if spec.name == "closedloop":
        return [[t for p in spec.problems for N in spec.horizons for t in _closed_tasks(spec, p, N, instances[p])]]
    if spec.name == "scaling":
        return [[t for p in spec.problems for t in _open_tasks(spec, p, N, instances[p])] for N in spec.horizons]
    if spec.name == "peers":
        return [[t for p in spec.problems for N in spec.horizons for t in _peer_tasks(spec, p, N, instances[p])]]
    raise ModelError(f"suite: expected one of {SUITES + EXTRA_SUITES}, got {spec.name!r}")


def run_order(tasks: Sequence[Task]) -> list[Task]:
    """``tasks`` in the order to run them: where every task repeats its timed solve, state by state.

    Within a problem and horizon (in their first order of appearance) tasks that repeat their
    timed solve (``repeat`` > 1, the row keeping the median) are sorted by instance, stably, so
    that the methods of one state run one after the other. The machines are shared and their
    speed drifts over seconds: run method by method, a slow window falls on the rows of one
    method and biases the ratios between methods (the peers suite on commit 284c24e: ``bnb``
    1.6-1.8x slower per state at the same nodes, 270x gurobipy at N = 10 against 436x the run
    before); run state by state, it falls on every method of the same states, and the median
    drops the first, cold call after another method's. A single timed solve would pay that cold
    start itself (the problem-set run state by state: ``bnb``'s single solves 1.0-3.5x those of
    the run before, the slower methods' 0.7-1.9x), so single-shot suites keep the plan's order.
    The CSV keeps the canonical order of :func:`plan_suite` either way.
    """
    if not tasks or min(t.repeat for t in tasks) <= 1:
        return list(tasks)
    groups: dict[tuple[str, int], int] = {}
    for t in tasks:
        groups.setdefault((t.problem, t.horizon), len(groups))
    return sorted(tasks, key=lambda t: (groups[t.problem, t.horizon], t.instance))


def reference_task(task: Task) -> Task:
    """The task that computes the exact reference of ``task``'s instance.

    Open loop (and peers): the exact optimum of the same problem and variant, by 'enumerate'
    with DAQP (an active-set solver: exact to rounding) when the variant has at most
    :data:`SEQUENCE_CAP` sequences, else by 'bnb'. Closed loop: the exact RHOptC (exact variant,
    same method choice) simulated for ``steps``.
    """
    closed = task.kind in ("closedloop", "ref-closedloop")
    variant = "exact" if closed else task.variant
    if n_sequences(task.problem, variant, task.horizon) <= SEQUENCE_CAP:
        cfg = MethodConfig("enumerate", "daqp", "daqp")
    else:
        cfg = MethodConfig("bnb", "hybridmpc-activeset", None)
    return replace(task, suite="closedloop" if closed else "openloop",
                   kind="ref-closedloop" if closed else "ref-solve", method=cfg.method, solver=cfg.solver,
                   solver_arg=cfg.solver_arg, formulation=cfg.formulation, variant=variant,
                   controller="rhoptc" if closed else "",
                   time_limit=None, message="", repeat=1,
                   steps=task.steps if closed else 0)
