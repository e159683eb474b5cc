"""Methods layer, method 'svd': the SVD control vector construction of Section 3, steps (1)-(2).

For each mode sequence ``s`` of the restricted set (last mode never the dead zone, so (15) fixes
``u_{N-1}``; :func:`svd_problem`) the QP (16)-(17) is *not* solved. Step (1) builds a feasible
vector ``u_s^SVD`` from an interior point of (17) along the singular vectors of ``H`` (18),
approximating the unconstrained optimum (19) (:mod:`.geometry`), and its value ``V_s^SVD``
(the objective (16) including ``b``, i.e. V_N of (13)); a sequence whose (17) has no interior
point is not admissible (Definition 1) and is skipped. Step (2) keeps the sequence of least
value (20) and returns its full N-input sequence (21), the last input from (15).

* :class:`SVDSequence`, :func:`sequence_data` -- the state-independent data of each sequence
  (condensed QP and SVD (18)), built once and cached;
* :func:`svd_problem` -- the problem the construction runs over;
* :func:`prepare` -- validates the options and builds the data (also used by
  :class:`~hybridmpc.svd_control.SVDController`, the SVD Algorithm of Theorem 2);
* :func:`solve_svd` -- the method, as the registry (:mod:`hybridmpc.methods`) calls it: the
  rules 'analytic' and 'tightened' by the compiled loop of :mod:`.kernel` over the stacked
  data of :mod:`.tables`, 'chebyshev' by one LP per sequence; every rule visits the sequences
  in ascending order of a lower bound on ``V_s`` and stops where the bound exceeds the
  incumbent (the result is that of the full loop).

Values follow the library's QP convention (``V_N = 1/2 w'Hw + w'(F theta + a) + b``,
:class:`~hybridmpc.condense.ModeSequenceQP`), equal to the paper's
``u'[H u + 2(F x + a)] + b`` of step (1d). The interior-point rules and their measurements are
in ``docs/svd.md``.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..._validate import as_scalar
from ...condense import ModeSequenceQP, condenser
from ...errors import ModelError, SolverError
from ...problem import HorizonProblem, Solution
from ...status import FEASIBLE, NAMES, USER_LIMIT
from ...systems import BacklashSystem
from .._common import finish, raise_infeasible
from .geometry import LP_SOLVERS, analytic_centre, chebyshev_centre, svd_path, tightened_point
from .tables import svd_tables

__all__ = ["solve_svd", "prepare", "sequence_data", "svd_problem", "SVDSequence", "INTERIOR_RULES",
           "COMPILED_RULES", "MIN_RADIUS", "MARGIN", "COMPILED"]

#: Interior-point rules of step (1a), the default first (``Solution.extra['interior']``).
INTERIOR_RULES = ("analytic", "chebyshev", "tightened")
#: The rules computed by the compiled loop (:mod:`.kernel`); 'chebyshev' solves one LP per sequence.
COMPILED_RULES = ("analytic", "tightened")
#: Default smallest Chebyshev radius for a sequence to count as admissible.
MIN_RADIUS = 1e-8
#: Default tightening margin of ``interior='tightened'`` (in the working unit of the inputs).
MARGIN = 0.1
#: ``Solution.solver`` of the compiled construction: the library's own solvers (a dual
#: active-set nearest-point QP of Goldfarb and Idnani, Newton steps; :mod:`.centres`).
COMPILED = "hybridmpc-activeset"


# -------------------------------------------------------------------------------------------
# the restricted problem and its per-sequence data (state independent, built once)
# -------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SVDSequence:
    """State-independent data of one mode sequence for the SVD construction.

    Attributes
    ----------
    qp : ModeSequenceQP
        The condensed QP (16)-(17), in the form ``1/2 w'Hw + w'(F theta + a) + b``.
    S, V : singular values (decreasing) and vectors of ``H = V diag(S) V'`` (18) (``S`` twice
        the paper's, ``V`` the same).
    row_norms : (m,) Euclidean norms of the rows of ``L`` (for the Chebyshev centre).
    """

    qp: ModeSequenceQP
    S: np.ndarray
    V: np.ndarray
    row_norms: np.ndarray


def _deadzone_state(problem: HorizonProblem) -> tuple[bool, bool]:
    """(last stage excludes the dead zone, every stage excludes it) for a backlash problem."""
    dz = BacklashSystem.DEADZONE
    last = dz in problem.exclude_last_modes or dz in problem.exclude_modes
    return last, dz in problem.exclude_modes


def svd_problem(problem: HorizonProblem, no_deadzone: bool | None = None) -> HorizonProblem:
    """The problem whose sequences the SVD construction runs over.

    The construction needs ``u_{N-1}`` fixed by (15), i.e. the last mode is never the dead zone.

    Parameters
    ----------
    problem : HorizonProblem
    no_deadzone : bool, optional
        Only for a backlash problem whose last mode may still be the dead zone: passed to
        :meth:`HorizonProblem.restricted` (None: the paper's rule, no dead zone anywhere when
        ``Delta > r - l``, 2^N sequences; False keeps the dead zone at stages 0 ... N-2,
        2 * 3^(N-1) sequences).

    Returns
    -------
    HorizonProblem
        ``problem`` itself when its last mode is already never the dead zone (or its system
        is not a backlash: every allowed sequence is used, free inputs as condensed), else
        ``problem.restricted(no_deadzone)``, cached in ``problem.cache["svd_restricted"]``
        (the default rule) or ``problem.cache["svd_restricted", no_deadzone]``.

    Raises
    ------
    ModelError
        If ``no_deadzone`` is given for a problem that is already restricted in another way,
        or for a system that is not a backlash; for soft state bounds (the construction of
        Section 3 works on the inputs alone, the slacks have no place in it).
    """
    if problem.n_soft:
        raise ModelError("svd: soft state bounds (soft_weight) are not supported by the SVD construction of "
                         "Section 3, which works on the inputs alone; use 'bnb', 'enumerate' or 'miqp', or "
                         "make the bounds hard")
    if no_deadzone is not None and not isinstance(no_deadzone, (bool, np.bool_)):
        raise ModelError(f"no_deadzone: expected True, False or None, got {no_deadzone!r}")
    if not isinstance(problem.system, BacklashSystem):
        if no_deadzone is not None:
            raise ModelError("no_deadzone: only meaningful for a problem on a BacklashSystem")
        return problem
    last, everywhere = _deadzone_state(problem)
    if last:
        if no_deadzone is not None and bool(no_deadzone) != everywhere:
            raise ModelError(
                f"no_deadzone: the problem is already restricted (dead zone excluded "
                f"{'at every stage' if everywhere else 'at the last stage only'}); pass "
                f"no_deadzone=None or solve the unrestricted problem")
        return problem
    key: Any = "svd_restricted" if no_deadzone is None else ("svd_restricted", bool(no_deadzone))
    derived = problem.cache.get(key)
    if derived is None:
        derived = problem.cache[key] = problem.restricted(no_deadzone)
    return derived


def sequence_data(problem: HorizonProblem) -> list[SVDSequence]:
    """Per-sequence condensed QP and SVD (18) of ``problem`` (built once, cached)."""
    data = problem.cache.get("svd_data")
    if data is None:
        data = []
        cond = condenser(problem)
        for seq in cond.sequences():
            qp = cond.qp(seq)
            S, V = qp.eig
            if qp.n_free and not S[-1] > 0:
                raise ModelError(f"sequence {seq}: the Hessian H of (16) is not positive definite "
                                 f"(smallest eigenvalue {S[-1]:.3g}); R > 0 should make it so")
            data.append(SVDSequence(qp, S, V, np.linalg.norm(qp.L, axis=1)))
        problem.cache["svd_data"] = data
    return data


# -------------------------------------------------------------------------------------------
# step (1) for one sequence: the reference implementation (rule 'chebyshev', and the fallback of
# the compiled loop)
# -------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Candidate:
    index: int
    w: np.ndarray
    value: float
    radius: float | None
    margin: float | None
    r: int
    alpha: float


def _interior(data: SVDSequence, theta: np.ndarray, min_radius: float, solver: str,
              rule: str, margin: float = MARGIN) -> tuple[np.ndarray, float | None, float | None] | None:
    """Step (1a) for one sequence: ``(ubar, chebyshev_radius, margin used)``, or None if not admissible.

    'chebyshev' and 'analytic' first solve the Chebyshev-centre LP (its radius decides
    admissibility); 'tightened' decides it by the feasibility of the constraints tightened by
    ``min_radius`` (:func:`.geometry.tightened_point`). A sequence with no free input (N = 1)
    is admissible when its fixed rows hold.
    """
    qp = data.qp
    if not qp.admits(theta):
        return None
    rhs = qp.rhs(theta)
    if qp.n_free == 0:
        ok = bool(np.all(rhs >= -1e-9 * (1.0 + np.abs(rhs))))
        return (np.zeros(0), np.inf, None) if ok else None
    if rule == "tightened":
        u_uc = -data.V @ ((data.V.T @ qp.linear_term(theta)) / data.S)
        out = tightened_point(qp.L, rhs, data.row_norms, u_uc, max(margin, _min_margin(min_radius)),
                              _min_margin(min_radius))
        return None if out is None else (out[0], None, out[1])
    centre, radius = chebyshev_centre(qp.L, rhs, data.row_norms, solver)
    if not radius > min_radius:
        return None
    if not np.all(rhs - qp.L @ centre > 0):
        return None  # a radius at the solver's tolerance (min_radius ~ 0): no usable interior point
    if rule == "analytic":
        centre, _ = analytic_centre(qp.L, rhs, centre)
    return centre, radius, None


def _construct(data: SVDSequence, theta: np.ndarray, min_radius: float, solver: str, rule: str,
               margin: float = MARGIN, index: int = -1) -> _Candidate | None:
    """Step (1) for one sequence: the SVD vector and its value (1d), or None if not admissible."""
    inner = _interior(data, theta, min_radius, solver, rule, margin)
    if inner is None:
        return None
    ubar, radius, used = inner
    qp = data.qp
    w, r, alpha, _ = svd_path(data.S, data.V, qp.linear_term(theta), qp.L, qp.rhs(theta), ubar)
    return _Candidate(index, w, qp.value(w, theta), radius, used, r, alpha)


def _min_margin(min_radius: float) -> float:
    """The smallest tightening tried: ``min_radius``, at least 1e-12 (a strictly interior point)."""
    return max(min_radius, 1e-12)


# -------------------------------------------------------------------------------------------
# every sequence: bounds, order, the compiled loop or the LP loop
# -------------------------------------------------------------------------------------------
_log = logging.getLogger("hybridmpc.methods.svd")
#: Non-empty once this process has run the compiled loop (compiled, or loaded from the cache).
_WARM: list[bool] = []

#: No sequence yet (the incumbent's index in the compiled loop).
_NO_INDEX = np.iinfo(np.int64).max
#: Under a time limit the compiled loop runs on 1, 2, 4, ... up to this many sequences per call,
#: the clock read between calls.
_CHUNK = 64
#: The relative slack of the early exit (:data:`.kernel.BOUND_SLACK`).
_BOUND_SLACK = 1e-10


@dataclass
class _Run:
    """The outcome of one pass over the sequences (global indices)."""

    best: _Candidate | None = None
    values: dict[str, float] | None = None
    n_evaluated: int = 0
    n_not_admissible: int = 0
    n_bounded: int = 0
    n_fallback: int = 0
    timed_out: bool = False


def _state(group, theta: np.ndarray) -> dict[str, np.ndarray]:
    from .kernel import state_terms

    out = group.state_arrays()
    state_terms(theta, group.n_rows, group.J, group.W, group.VtF, group.Vta, group.S, group.LV, group.ginv,
                group.Y, group.y, group.c, group.n0, group.J0, group.W0, group.ne, group.E0, group.e0,
                out["rhs"], out["g"], out["ut"], out["b"], out["bound"], out["admitted"])
    return out


def _order(st: dict[str, np.ndarray], early_exit: bool) -> np.ndarray:
    """Admitted sequences (local indices), by ascending bound (by index without the early exit)."""
    cand = np.flatnonzero(st["admitted"])
    if not early_exit:
        return cand
    return cand[np.argsort(st["bound"][cand], kind="stable")]


def _better(value: float, index: int, best: _Candidate | None) -> bool:
    return best is None or value < best.value or (value == best.value and index < best.index)


def _run(work: HorizonProblem, theta: np.ndarray, rule: str, solver: str, min_radius: float, margin: float,
         early_exit: bool, deadline: float | None) -> _Run:
    """Steps (1)-(2) over every sequence of ``work`` (the compiled loop, or one LP per sequence)."""
    data = sequence_data(work)
    tabs = svd_tables(work, data)
    out = _Run(values={})
    for grp in tabs.groups:
        if rule == "chebyshev":
            _lp_group(out, grp, data, tabs.labels, theta, solver, min_radius, early_exit, deadline)
        else:
            _compiled_group(out, grp, data, tabs.labels, theta, rule, solver, min_radius, margin, early_exit,
                            deadline)
        if out.timed_out:
            break
    return out


def _lp_group(out: _Run, grp, data, labels, theta, solver, min_radius, early_exit, deadline) -> None:
    """Rule 'chebyshev': one LP per sequence, in ascending bound order, stopping at the bound."""
    st = _state(grp, theta)
    order = _order(st, early_exit)
    bound = st["bound"]
    out.n_not_admissible += grp.size - order.size
    for pos, s in enumerate(order):
        if deadline is not None and time.perf_counter() > deadline:
            out.timed_out = True
            return
        best = out.best
        if early_exit and best is not None and bound[s] - _BOUND_SLACK * (1.0 + abs(bound[s])) > best.value:
            out.n_bounded += order.size - pos
            return
        gi = int(grp.idx[s])
        cand = _construct(data[gi], theta, min_radius, solver, "chebyshev", index=gi)
        if cand is None:
            out.n_not_admissible += 1
            continue
        out.n_evaluated += 1
        out.values[labels[gi]] = cand.value
        if _better(cand.value, gi, best):
            out.best = cand


def _compiled_group(out: _Run, grp, data, labels, theta, rule, solver, min_radius, margin, early_exit,
                    deadline) -> None:
    """Rules 'analytic' and 'tightened': the compiled loop of :mod:`.kernel` (in chunks under a time limit)."""
    from . import kernel as K

    code = K.ANALYTIC if rule == "analytic" else K.TIGHTENED
    mmin = _min_margin(min_radius)
    mg = max(margin, mmin)
    best_v = np.inf if out.best is None else out.best.value
    best_i = _NO_INDEX if out.best is None else out.best.index
    if deadline is None:
        best_v, best_i, counts, status, value, wout, rout, aout, mout = K.solve_group(
            theta, code, mg, mmin, early_exit, best_v, best_i, grp.idx, grp.n_rows, grp.L, grp.LV, grp.J, grp.W,
            grp.norms, grp.ginv, grp.V, grp.S, grp.VtF, grp.Vta, grp.Y, grp.y, grp.c, grp.n0, grp.J0, grp.W0,
            grp.ne, grp.E0, grp.e0)
        n_ev, n_na, n_bd, n_fail = counts
    else:
        st = _state(grp, theta)
        order = _order(st, early_exit)
        bound = st["bound"] if early_exit else np.full(grp.size, -np.inf)
        n = grp.size
        status, value, wout = np.zeros(n, dtype=np.int64), np.full(n, np.inf), np.zeros((n, grp.k))
        rout, aout, mout = np.zeros(n, dtype=np.int64), np.ones(n), np.zeros(n)
        done, size = 0, 1
        while done < order.size:
            if time.perf_counter() > deadline:
                out.timed_out = True
                break
            part = order[done:done + size]
            size = min(2 * size, _CHUNK)
            best_v, best_i, n_done = K.construct(part, grp.idx, code, mg, mmin, grp.n_rows, grp.L, grp.LV, grp.V,
                                                 grp.S, grp.norms, st["rhs"], st["g"], st["ut"], st["b"],
                                                 bound, best_v, best_i, status, value, wout, rout, aout, mout)
            done += n_done
            if n_done < part.size:
                break
        reached = status[order[:done]]
        n_ev = int(np.count_nonzero(reached == K.EVALUATED))
        n_fail = int(np.count_nonzero(reached == K.FAILED))
        n_na = grp.size - order.size + done - n_ev - n_fail
        n_bd = 0 if out.timed_out else order.size - done
    out.n_evaluated += n_ev
    out.n_not_admissible += n_na
    out.n_bounded += n_bd
    idx, values = grp.idx, out.values
    ev = np.flatnonzero(status == K.EVALUATED)
    values.update(zip([labels[i] for i in idx[ev].tolist()], value[ev].tolist()))
    if best_i != _NO_INDEX and (out.best is None or best_i != out.best.index):  # the winner is in this group
        s = int(np.searchsorted(idx, best_i))
        out.best = _Candidate(int(best_i), wout[s].copy(), float(value[s]), None, float(mout[s]), int(rout[s]),
                              float(aout[s]))
    if not n_fail:
        return
    for s in np.flatnonzero(status == K.FAILED):  # numerical trouble: the reference implementation
        out.n_fallback += 1
        gi = int(idx[s])
        cand = _construct(data[gi], theta, min_radius, solver, rule, margin, gi)
        if cand is None:
            out.n_not_admissible += 1
            continue
        out.n_evaluated += 1
        values[labels[gi]] = cand.value
        if _better(cand.value, gi, out.best):
            out.best = cand


# -------------------------------------------------------------------------------------------
# options, prepare and the method
# -------------------------------------------------------------------------------------------
def _resolve(problem: HorizonProblem, solver: str | None, options: dict,
             names: bool = True) -> tuple[HorizonProblem, str, float, str, float, bool]:
    """Check the options (names by the registry record unless ``names`` is False, values here).

    Returns ``(work, solver, min_radius, rule, margin, early_exit)``.
    """
    if names and options:  # the names, as the front door checks them (for the callers with **options)
        from .. import get

        get("svd").check_options(options)
    rule = options.get("interior", INTERIOR_RULES[0])
    if rule not in INTERIOR_RULES:
        raise ModelError(f"interior: expected one of {INTERIOR_RULES} (the interior point of step (1a)), "
                         f"got {rule!r}")
    solver = "clarabel" if solver is None else solver
    if solver not in LP_SOLVERS:
        raise ModelError(f"solver: expected one of {LP_SOLVERS} (the Chebyshev-centre LP) for method 'svd', "
                         f"got {solver!r}")
    min_radius = _number(options.get("min_radius", MIN_RADIUS), "min_radius", strict=False)
    margin = _number(options.get("margin", MARGIN), "margin", strict=True)
    early_exit = options.get("early_exit", True)
    if not isinstance(early_exit, (bool, np.bool_)):
        raise ModelError(f"early_exit: expected True or False, got {early_exit!r}")
    return svd_problem(problem, options.get("no_deadzone")), solver, min_radius, rule, margin, bool(early_exit)


def _number(value, name: str, strict: bool) -> float:
    """A finite float ``> 0`` (``strict``) or ``>= 0`` (the solve loop's case first)."""
    if type(value) is float and value < np.inf and (value > 0.0 if strict else value >= 0.0):
        return value
    return as_scalar(value, name, positive=strict, nonnegative=not strict)


def prepare(problem: HorizonProblem, solver: str | None = None, **options) -> HorizonProblem:
    """Validate the options of method 'svd' and build its state-independent data once.

    Returns the problem the construction runs over (:func:`svd_problem`), with its condensed
    QPs and SVDs (18) cached (:func:`sequence_data`) and stacked (:func:`.tables.svd_tables`), and
    the compiled loop loaded, so that later solves only do the state-dependent work. Raises
    :class:`ModelError` for a bad option.
    """
    work, solver, min_radius, rule, margin, early_exit = _resolve(problem, solver, options)
    svd_tables(work, sequence_data(work))
    if rule in COMPILED_RULES:  # compile (or load) the loop now, not in the first timed solve
        _warm_up(work, solver, min_radius, rule, margin, early_exit)
    return work


def _warm_up(work: HorizonProblem, solver: str, min_radius: float, rule: str, margin: float,
             early_exit: bool) -> None:
    """Run the compiled loop once (at ``theta = 0``), announcing a first compilation
    (:func:`.kernel.compiling`: a WARNING of the logger ``hybridmpc.methods.svd``, printed on
    stderr unless the application configures logging)."""
    if _WARM:
        return
    from . import kernel

    theta = np.zeros(sequence_data(work)[0].qp.J.shape[1]) if len(sequence_data(work)) else None
    with kernel.compiling():
        if theta is not None:
            _run(work, theta, rule, solver, min_radius, margin, early_exit, None)
            _run(work, theta, rule, solver, min_radius, margin, early_exit, time.perf_counter() + 60.0)
    _WARM.append(True)


def solve_svd(problem: HorizonProblem, theta: np.ndarray, solver: str | None = None,
              time_limit: float | None = None, interior: str = INTERIOR_RULES[0], no_deadzone: bool | None = None,
              min_radius: float = MIN_RADIUS, margin: float = MARGIN, early_exit: bool = True) -> Solution:
    """The SVD control vector construction, steps (1)-(2) of Section 3 (suboptimal).

    Parameters
    ----------
    problem : HorizonProblem
        If its last mode may be the dead zone, the construction runs over
        ``problem.restricted()`` (:func:`svd_problem`), cached in
        ``problem.cache["svd_restricted"]``.
    theta : (1 + nx,) array
        ``[u_{-1}; x_0]`` (:meth:`HorizonProblem.theta`).
    solver : {'clarabel', 'highs'}, default 'clarabel'
        LP backend of the Chebyshev centre: rule 'chebyshev', and the reference implementation
        that redoes a sequence after a numerical failure of the compiled loop.
    interior : {'analytic', 'chebyshev', 'tightened'}, default 'analytic'
        The interior point ``ubar`` of step (1a) (``docs/svd.md``): the analytic centre of (17),
        its Chebyshev centre (one LP), or the paper's rule, the point nearest to ``u_UC`` of
        (17) tightened by ``margin``.
    no_deadzone : bool, optional
        Passed to :meth:`HorizonProblem.restricted` (default: the paper's rule).
    min_radius : float, default 1e-8
        A sequence is admissible when (17) contains a ball of this radius: its Chebyshev radius
        exceeds it ('chebyshev'), or (17) tightened by it is feasible (the compiled rules).
    margin : float, default 0.1
        Rule 'tightened': every row of (17) moved inwards by ``margin * ||L_i||`` (halved while
        that leaves no point, down to ``min_radius``). Rule 'analytic': the same point (or the
        previous sequence's centre, when it lies inside) starts Newton's method; the centre does
        not depend on it. Working units of the inputs.
    early_exit : bool, default True
        Visit the sequences by ascending lower bound on ``V_s`` and stop where it exceeds the
        incumbent (same result; False evaluates every admissible sequence, in order).
    time_limit : float, optional
        Seconds. When it runs out the best sequence so far is returned with status
        'user_limit'; :class:`SolverError` if no admissible sequence was found yet.

    Returns
    -------
    Solution
        Status 'feasible'; ``inputs`` the full sequence (21), the last input from (15);
        ``cost`` V_N of (13) re-simulated through the true system; ``n_sequences`` the
        sequences of the restricted set, ``n_pruned`` those not evaluated (not admissible, or
        skipped by the bound), ``n_qp`` the admissible ones evaluated. ``solver``:
        'hybridmpc-activeset' for the compiled rules (``+clarabel``/``+highs`` when the
        reference implementation redid a sequence), the LP backend for 'chebyshev'. ``extra``:
        ``interior`` (the rule), ``margin`` (the margin used for the winner, 'tightened' only,
        else None), ``radius`` (Chebyshev radius of the winner's (17),
        'chebyshev' only, else None), ``r`` and ``alpha`` (where its path stopped, 0-based
        component index), ``alphas`` (its steps), ``unconstrained`` (every alpha = 1: the winner
        is its sequence's unconstrained optimum), ``qp_value`` (its V_s of step (1d)),
        ``values`` (V_s of every sequence evaluated, keyed by the 1-based mode string),
        ``n_not_admissible``, ``n_bounded`` (skipped by the bound), ``n_fallback`` (redone by the
        reference implementation), ``n_sequences_problem`` (sequences of the problem handed in).

    Raises
    ------
    InfeasibleError
        If no sequence is admissible (``zeta`` not in Z_N of Definition 1).
    """
    theta = problem.check_theta(theta)
    options = {"interior": interior, "no_deadzone": no_deadzone, "min_radius": min_radius, "margin": margin,
               "early_exit": early_exit}
    work, solver, min_radius, rule, margin, early_exit = _resolve(problem, solver, options, names=False)
    if time_limit is not None:
        time_limit = as_scalar(time_limit, "time_limit", positive=True)
    data = sequence_data(work)  # model building, excluded from the timing
    svd_tables(work, data)
    if not _WARM and rule in COMPILED_RULES:
        _warm_up(work, solver, min_radius, rule, margin, early_exit)
    t0 = time.perf_counter()
    run = _run(work, theta, rule, solver, min_radius, margin, early_exit,
               None if time_limit is None else t0 + time_limit)
    elapsed = time.perf_counter() - t0
    best = run.best
    if best is None and run.timed_out:
        raise SolverError(f"svd found no admissible sequence within time_limit = {time_limit:g} s")
    if best is None:
        raise_infeasible(work, theta, f"no admissible SVD sequence: none of the {len(data)} restricted mode "
                                      f"sequences has an interior point of (17) (Chebyshev radius > "
                                      f"{min_radius:g}), so zeta is not in Z_N (Definition 1)")
    qp = data[best.index].qp
    alphas = (1.0,) * best.r + (best.alpha,) if qp.n_free else ()
    r = best.r if qp.n_free else -1
    compiled = rule in COMPILED_RULES
    label = (COMPILED + (f"+{solver}" if run.n_fallback else "")) if compiled else solver
    extra = {"interior": rule, "lp_solver": solver if (run.n_fallback or not compiled) else None,
             "margin": best.margin if rule == "tightened" else None, "radius": best.radius, "r": r,
             "alpha": best.alpha, "alphas": alphas, "unconstrained": all(a == 1.0 for a in alphas),
             "qp_value": best.value, "values": run.values,
             "n_not_admissible": run.n_not_admissible, "n_bounded": run.n_bounded, "n_fallback": run.n_fallback,
             "n_sequences_problem": problem.n_sequences}
    return finish(work, theta, qp.inputs(best.w, theta), qp.sequence, method="svd", solver=label,
                  status=NAMES[USER_LIMIT] if run.timed_out else NAMES[FEASIBLE], solve_time=elapsed,
                  n_sequences=len(data), n_pruned=len(data) - run.n_evaluated, n_qp=run.n_evaluated, extra=extra)
