"""Methods layer: the registry of solution methods and the one front door, :func:`solve`.

Each method is a :class:`Method` record: its name, whether it is exact, its options with their
defaults, whether it takes ``time_limit``, and where its implementation lives. Implementations
are imported on first use, so ``import hybridmpc`` loads no solver package (CVXPY, SCIP, numba).

:func:`solve` validates the state once (:meth:`HorizonProblem.theta`), checks the options
against the record, solves the problem in its working unit (:attr:`HorizonProblem.unit`) and
re-simulates the answer through the true system (:func:`._common.finish`); the methods
themselves may assume clean input. :meth:`HorizonProblem.solve` is a thin delegate of it.
"""

from __future__ import annotations

import difflib
import importlib
from dataclasses import dataclass, field
from typing import Any
from collections.abc import Callable, Mapping

from ..errors import ModelError
from ..problem import HorizonProblem, Solution, _install_front_door

__all__ = ["Method", "REGISTRY", "METHODS", "EXACT_METHODS", "get", "solve", "prepare", "compile_ahead", "Compiled",
           "COMPILED_PARTS"]


@dataclass(frozen=True)
class Method:
    """One solution method of :func:`solve`.

    Attributes
    ----------
    name : what ``method=`` takes.
    exact : whether it returns the optimum over the allowed mode sequences.
    summary : one line for listings.
    options : option name -> default (``solver`` and ``time_limit`` excluded).
    time_limit : whether it takes ``time_limit`` (seconds).
    solvers : the backends ``solver=`` takes (empty: any, checked by the method).
    module, function : the implementation, ``function(problem, theta, solver=..., **options)``.
    prepare_function : in the same module, ``prepare(problem, **options)`` builds the
        state-independent data (models, condensed QPs, compiled tables) so that solves pay only
        for the solve.
    exhaustive : whether its work visits every mode sequence (benchmarks cap the horizon).
    variant_option : the option that names the method's variant in benchmark rows (their
        ``formulation`` column and ``--methods name:solver:variant``): 'miqp' its MLD formulation,
        'svd' its interior-point rule; None for the others.
    """

    name: str
    exact: bool
    summary: str
    options: Mapping[str, Any]
    time_limit: bool
    module: str
    function: str
    prepare_function: str | None = None
    solvers: tuple[str, ...] = field(default=())
    exhaustive: bool = False
    variant_option: str | None = None

    @property
    def run(self) -> Callable[..., Solution]:
        """The implementation (imported on first use)."""
        return getattr(importlib.import_module(self.module, __name__), self.function)

    def check_options(self, options: Mapping[str, Any]) -> None:
        """Raise :class:`ModelError` for an option this method does not take (with a suggestion)."""
        valid = sorted([*self.options, "solver"] + (["time_limit"] if self.time_limit else []))
        for key in options:
            if key not in valid:
                close = difflib.get_close_matches(key, valid, n=1)
                hint = f"; did you mean {close[0]!r}?" if close else ""
                raise ModelError(f"{key}: unknown option of method {self.name!r}{hint} (valid options: {valid})")

    def prepare(self, problem: HorizonProblem, **options) -> None:
        """Build what the method needs that does not depend on the state (changes timings only).

        ``options`` are the method's (e.g. ``formulation`` for 'miqp'); the data are built for
        the problem the method solves, :attr:`HorizonProblem.working`.
        """
        if self.prepare_function is not None:
            getattr(importlib.import_module(self.module, __name__), self.prepare_function)(problem.working,
                                                                                         **options)


#: Every method, by name.
REGISTRY: dict[str, Method] = {m.name: m for m in (
    Method("enumerate", True, "one QP (16)-(17) per mode sequence, the best kept (the paper's RHOptC)",
           {"prune": True}, True, ".enumerate", "solve_enumerate", "prepare", ("clarabel", "daqp"),
           exhaustive=True),
    Method("miqp", True, "the MLD model with binary modes and big-M, one MIQP through CVXPY",
           {"polish": True, "formulation": None, "root": False}, True, ".miqp", "solve_miqp", "prepare",
           variant_option="formulation"),
    Method("bnb", True, "best-first branch and bound over mode prefixes (compiled)",
           {"incumbent": None, "max_nodes": None, "leaves": None, "engine": "auto", "progress": None,
            "progress_every": 1.0, "probe": False, "improve": None}, True, ".bnb",
           "solve_bnb", "prepare", ("daqp",)),
    Method("svd", False, "the SVD control-vector construction of Section 3 (feasible, suboptimal)",
           {"interior": "analytic", "no_deadzone": None, "min_radius": 1e-8, "margin": 0.1, "early_exit": True},
           True, ".svd", "solve_svd", "prepare", ("clarabel", "highs"),
           exhaustive=True, variant_option="interior"),
)}

#: Every method name accepted by ``solve(..., method=name)``, mapped to its implementation
#: (kept for compatibility: the records are in :data:`REGISTRY`).
METHODS = tuple(REGISTRY)

#: Methods that return the exact optimum of the (allowed-sequence) problem.
EXACT_METHODS = tuple(name for name, m in REGISTRY.items() if m.exact)


def get(method: str) -> Method:
    """The record of ``method``, or a :class:`ModelError` listing the methods (with a suggestion)."""
    record = REGISTRY.get(method) if isinstance(method, str) else None
    if record is None:
        close = difflib.get_close_matches(str(method), list(REGISTRY), n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ModelError(f"method: expected one of {sorted(REGISTRY)}, got {method!r}{hint}")
    return record


def solve(problem: HorizonProblem, x0, u_prev=None, method: str = "enumerate", solver: str | None = None, *,
          x_ref=None, u_ref=None, **options) -> Solution:
    """Solve the horizon problem (7)-(14) at ``x0`` and ``u_{-1} = u_prev`` by ``method``.

    Parameters
    ----------
    problem : HorizonProblem
    x0 : (nx,) state (``[z_0; xi_0]`` for the backlash)
    u_prev : float
        The previous input ``u_{-1}`` of (11).
    method : str
        A name of :data:`REGISTRY`: 'enumerate', 'miqp', 'bnb' or 'svd'.
    solver : str, optional
        The method's backend; its default when None.
    x_ref, u_ref : optional
        References to track (constant or per stage, :meth:`HorizonProblem.theta`); with either,
        the problem's tracking twin (:meth:`HorizonProblem.with_tracking`) is solved.
    **options
        The method's options (:attr:`Method.options`, and ``time_limit`` where it applies).

    Returns
    -------
    Solution
        Inputs re-simulated through the true system; the cost is (13) along that simulation.

    Raises
    ------
    ModelError
        Bad state, method or option.
    InfeasibleError
        No input sequence meets the constraints.
    SolverError
        A backend failed, or its answer failed the library's checks.
    """
    record = get(method)
    if options:
        record.check_options(options)
    if x_ref is None and u_ref is None:
        if method == "bnb" and solver in (None, "daqp") and set(options) <= {"time_limit"}:
            # the compiled control step of BnBSolver, kept on the problem (None: the full path decides)
            from .bnb.solver import front_door

            sol = front_door(problem, x0, u_prev, options.get("time_limit"))
            if sol is not None:
                return sol
    else:
        problem = problem.with_tracking()
    return full_path(problem, x0, u_prev, record, solver, x_ref, u_ref, options)


def full_path(problem: HorizonProblem, x0, u_prev, record: Method, solver, x_ref, u_ref, options) -> Solution:
    """:func:`solve` without the compiled fast path of 'bnb': the state validated, the method run in
    the problem's working unit (``problem`` already the tracking twin where references are given)."""
    from ._common import solve_in_units

    theta = problem.theta(x0, u_prev, x_ref, u_ref)
    return solve_in_units(problem, theta, record.run, solver=solver, **options)


def prepare(problem: HorizonProblem, method: str, **options) -> None:
    """Build what ``method`` needs that does not depend on the state (condensed QPs, the MLD
    model, the branch-and-bound tree), so that later solves pay only for the solve itself.

    Changes timings, never results.
    """
    get(method).prepare(problem, **options)


@dataclass(frozen=True)
class Compiled:
    """One part of :func:`compile_ahead`.

    Attributes
    ----------
    part : str
        What the part is, as its first-compilation notice names it.
    seconds : float
        Wall time of the part here (compiling it, or loading it from numba's cache, and the solve
        that does so).
    compiled : bool
        Whether numba compiled anything (False: every function was loaded from its on-disk cache
        or had been compiled earlier in this process).
    expected : tuple of float
        The part's measured compilation time from an empty cache on the development machines,
        fastest and slowest (the notice's "about 10-23 s").
    cache_dir : str
        Where numba caches it.
    """

    part: str
    seconds: float
    compiled: bool
    expected: tuple[float, float]
    cache_dir: str


def _bnb_search() -> tuple:
    """The compiled search of 'bnb' (and the tables' factorization): what the full path needs; the
    first ``problem.solve(..., method='bnb')`` compiles it, and a child process then the control
    step (the part 'bnb-step')."""
    from .. import examples
    from .bnb import kernel

    prepare(examples.seron2005(5), "bnb")
    return kernel.COMPILING, kernel.COMPILE_SECONDS, kernel.cache_dir()


def _bnb_step() -> tuple:
    """The first BnBController / BnBSolver: the compiled control step."""
    from .. import examples
    from .bnb import compiled_step, kernel

    compiled_step.CompiledStep(examples.seron2005(5))(examples.SERON2005_X0, examples.SERON2005_U_PREV)
    compiled_step.compile_step()  # (the step above takes the full path while a child still compiles it)
    return compiled_step.COMPILING, compiled_step.COMPILE_SECONDS, kernel.cache_dir()


def _svd() -> tuple:
    """The first 'svd' solve or SVDController: the compiled construction."""
    from .. import examples
    from .svd import kernel

    problem = examples.seron2005(5, restricted=True)
    solve(problem, examples.SERON2005_X0, examples.SERON2005_U_PREV, method="svd")
    return kernel.COMPILING, kernel.COMPILE_SECONDS, kernel.cache_dir()


#: What :func:`compile_ahead` compiles, in order: name -> the solve that compiles the part.
COMPILED_PARTS: dict[str, Callable[[], tuple]] = {
    "bnb": _bnb_search,  # the search (the first problem.solve(..., method='bnb') compiles both 'bnb' parts)
    "svd": _svd,  # the first problem.solve(..., method='svd') / SVDController
    # the compiled control step (BnBController, BnBSolver, the front door): compiled by the child
    # process of the first part meanwhile, so that 'svd' compiles here instead of waiting for it
    "bnb-step": _bnb_step,
}


def compile_ahead(parts=None, progress: Callable[[Compiled], None] | None = None) -> list[Compiled]:
    """Compile now everything a first session compiles, so that later processes load it from numba's cache.

    Each part runs the solve that compiles it on the paper's problem (``examples.seron2005(5)``;
    the compiled code serves every problem: its types do not depend on the problem's sizes).
    A part that compiles logs its notice first (:func:`hybridmpc._compile.compiling`); on a warm cache the
    whole takes about a second. This is ``hybridmpc prepare``.

    Parameters
    ----------
    parts : list of str, optional
        Names of :data:`COMPILED_PARTS` (default: all).
    progress : callable, optional
        Called with each part's :class:`Compiled` as soon as it is done.

    Returns
    -------
    list of Compiled
        One per part, in order.
    """
    import time

    from .._compile import watch_compilation

    names = list(COMPILED_PARTS) if parts is None else list(parts)
    unknown = [n for n in names if n not in COMPILED_PARTS]
    if unknown:
        raise ModelError(f"parts: unknown {unknown}; expected some of {list(COMPILED_PARTS)}")
    out = []
    for name in names:
        seen: list[bool] = []
        t0 = time.perf_counter()
        with watch_compilation(lambda: seen.append(True)):
            part, expected, where = COMPILED_PARTS[name]()
        out.append(Compiled(part, time.perf_counter() - t0, bool(seen), tuple(map(float, expected)), str(where)))
        if progress is not None:
            progress(out[-1])
    return out


_install_front_door(solve)
