"""Method 'svd': the SVD control vector construction of Section 3 (steps (1)-(2)), suboptimal.

For each mode sequence ``s`` of the restricted set, the QP (16)-(17) in the free inputs ``w`` is
*not* solved. Instead (step (1)):

(a) an interior point ``ubar`` of the polytope (17) is computed -- by default its **analytic
    centre** (see "Interior point rule" below), after one small LP (the Chebyshev centre)
    that decides whether (17) has an interior at all;
(b) the unconstrained optimum ``u_UC = -H^{-1}(F theta + a)`` of (16) is written in the singular
    vectors of ``H = V S V'`` (18), measured from ``ubar``: ``c = V'(u_UC - ubar)``, so that
    ``ubar + V c = u_UC`` -- this is (19) shifted to the interior point;
(c) the components are added one at a time, largest singular value first,
    ``u_{r,alpha} = ubar + sum_{j<=r} v_j c_j + alpha v_{r+1} c_{r+1}``, with ``alpha in [0, 1]``
    the largest step that keeps (17) (an exact ratio test), stopping at the first ``r`` with
    ``alpha < 1``;
(d) ``V_s = u'[H u + 2(F theta + a)] + b`` (the value of (16) *including* ``b``, i.e. V_N of
    (13)).

Step (2) keeps the sequence with the least ``V_s`` (20) and returns its full N-input sequence
(21), the last input fixed by (15).

Sequence set
------------
The construction needs ``u_{N-1}`` fixed by (15), i.e. the last mode is never the dead zone.
When the problem handed in still allows it (for example the exact 3^N problem of
``seron2005(N)``), the method works on ``problem.restricted()`` instead -- the paper's set:
last mode not the dead zone, and no dead zone anywhere when ``Delta > r - l`` (2^N sequences).
That derived problem is built once and cached in ``problem.cache["svd_restricted"]``. The
``no_deadzone`` option overrides the 2^N rule (``False`` keeps the dead zone at stages
0 ... N-2: 2 * 3^(N-1) sequences). A problem on a PWA system that is not a backlash is used as
it is (every allowed sequence, free inputs as condensed).

Interior point rule
-------------------
Two rules are implemented (option ``interior``); both first solve the Chebyshev-centre LP::

    max t   s.t.   L_i w + ||L_i||_2 t <= W_i - J_i theta,   t <= t_cap,

(Clarabel by default, HiGHS with ``solver="highs"``). Its optimum ``t*`` is the radius of the
largest ball inside (17): the paper's "tightening the constraints" (every constraint moved
inwards by ``t`` along its normal) pushed as far as it goes. A sequence whose radius is
``<= min_radius`` (default 1e-8; ``t* < 0`` means (17) is empty) has no interior point: it is
*not admissible* (Definition 1), it is skipped and counted in ``n_pruned``. Then

* ``interior="analytic"`` (default): ``ubar`` is the **analytic centre** of (17), the unique
  maximiser of ``sum_i log(W_i - J_i theta - L_i w)``, found by damped Newton steps from the
  Chebyshev centre (strictly feasible, so every iterate is). It is unique (strictly concave
  barrier on a bounded polytope; (17) is bounded because the rate limit (10) bounds every
  input), strictly interior, and continuous in ``theta``.
* ``interior="chebyshev"``: ``ubar`` is the Chebyshev centre returned by the LP. It is often
  *not unique* on these polytopes (the largest ball touches the two faces of a rate-limit slab
  and can slide between them); the LP solver's choice then decides ``ubar`` (Clarabel returns
  a relative-interior point of the set of centres, HiGHS a vertex of it), and the SVD value can
  change a lot with it (measured on the Section 4 example: 141.6 with Clarabel's centre, 303.8
  with HiGHS', for the same state).

The analytic centre is the default because it is a function of the constraints alone, so the
result does not depend on the LP backend (Clarabel and HiGHS starts agree to 1e-15); on 1000
random states of the Section 4 example (N = 5, ``z0 in [-0.5, 0.5]``, ``xi0 in [-2, 2]^2``,
``u_{-1} in [-0.5, 0.5]``) its open-loop gap ``(V^SVD - V^OPT) / V^OPT`` to the exact (3^N)
optimum is about the Chebyshev centre's (Clarabel): median 4.9 % against 5.1 %, mean 10.3 %
against 11.4 %.
Both rules depend on the Euclidean metric of ``w`` (the free inputs ``u_0 ... u_{N-2}``
themselves for the backlash) and on the rows of (17) as condensed (a redundant row still
pushes the analytic centre).

A sequence with no free input (N = 1) is admissible when its fixed rows hold; its value is ``b``.

The ratio test can return ``alpha = 0``: after a full step (``alpha = 1``) the point may lie on
a face of (17), and a next direction that leaves through that face cannot move at all. The
construction then stops at that point (the paper's ``alpha in (0, 1]`` assumes this never
happens).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
import scipy.sparse as sp

from .._validate import as_scalar, as_vector
from ..condense import ModeSequenceQP
from ..errors import ModelError, SolverError
from ..problem import HorizonProblem, Solution
from ..systems import BacklashSystem
from ._common import check_options, finish, raise_infeasible

__all__ = ["solve_svd", "prepare", "sequence_data", "svd_path", "chebyshev_centre", "analytic_centre",
           "svd_problem", "SVDSequence", "is_admissible", "admissible_map", "LP_SOLVERS", "INTERIOR_RULES",
           "MIN_RADIUS"]

#: LP backends for the Chebyshev centre.
LP_SOLVERS = ("clarabel", "highs")
#: Interior-point rules of step (1a), the default first (``Solution.extra['interior']``).
INTERIOR_RULES = ("analytic", "chebyshev")
#: Default smallest Chebyshev radius for a sequence to count as admissible.
MIN_RADIUS = 1e-8

_OPTIONS = ("interior", "no_deadzone", "min_radius")
# a step direction's row product below this (relative to |L_i| |d|) is treated as zero
_DIRECTION_TOL = 1e-12


# -------------------------------------------------------------------------------------------
# the restricted problem and its per-sequence data (state independent, built once)
# -------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SVDSequence:
    """State-independent data of one mode sequence for the SVD construction.

    Attributes
    ----------
    qp : ModeSequenceQP
        The condensed QP (16)-(17).
    S, V : singular values (decreasing) and vectors of ``H = V diag(S) V'`` (18).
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

    Parameters
    ----------
    problem : HorizonProblem
    no_deadzone : bool, optional
        Only for a backlash problem whose last mode may still be the dead zone: passed to
        :meth:`HorizonProblem.restricted` (None: the paper's rule, no dead zone anywhere when
        ``Delta > r - l``).

    Returns
    -------
    HorizonProblem
        ``problem`` itself when its last mode is already never the dead zone (or its system
        is not a backlash), else ``problem.restricted(no_deadzone)``, cached in
        ``problem.cache["svd_restricted"]`` (the default rule) or
        ``problem.cache["svd_restricted", no_deadzone]``.

    Raises
    ------
    ModelError
        If ``no_deadzone`` is given for a problem that is already restricted in another way,
        or for a system that is not a backlash.
    """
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
        for seq in problem.condenser.sequences():
            qp = problem.condenser.qp(seq)
            S, V = qp.eig
            if qp.n_free and not S[-1] > 0:
                raise ModelError(f"sequence {seq}: the Hessian H of (16) is not positive definite "
                                 f"(smallest eigenvalue {S[-1]:.3g}); R > 0 should make it so")
            data.append(SVDSequence(qp, S, V, np.linalg.norm(qp.L, axis=1)))
        problem.cache["svd_data"] = data
    return data


# -------------------------------------------------------------------------------------------
# step (1a): the interior point
# -------------------------------------------------------------------------------------------
def chebyshev_centre(L: np.ndarray, rhs: np.ndarray, row_norms: np.ndarray | None = None,
                     solver: str = "clarabel") -> tuple[np.ndarray, float]:
    """Chebyshev centre of ``{w : L w <= rhs}``: the centre of the largest inscribed ball.

    Solves the LP ``max t`` s.t. ``L w + ||L_i|| t <= rhs``, ``t <= t_cap`` (``t_cap`` a loose
    cap, so the LP is bounded even for an unbounded polytope).

    Parameters
    ----------
    L : (m, k) array
    rhs : (m,) array
    row_norms : (m,) array, optional
        ``||L_i||_2`` (computed when not given).
    solver : {'clarabel', 'highs'}

    Returns
    -------
    centre : (k,) array
    radius : float
        Radius ``t*`` of the largest ball; negative when the polytope is empty (then ``centre``
        is the point of least scaled violation), ``t_cap`` when it is unbounded.

    Raises
    ------
    SolverError
        If the LP backend fails.
    ModelError
        For an unknown ``solver``.
    """
    m, k = L.shape
    n = np.linalg.norm(L, axis=1) if row_norms is None else row_norms
    cap = 1e3 * (1.0 + float(np.max(np.abs(rhs), initial=0.0)))
    if m == 0:
        return np.zeros(k), cap
    c = np.zeros(k + 1)
    c[-1] = -1.0
    if solver == "clarabel":
        import clarabel

        settings = clarabel.DefaultSettings()
        settings.verbose = False
        settings.tol_gap_abs = settings.tol_gap_rel = settings.tol_feas = 1e-10
        settings.presolve_enable = False
        A = np.zeros((m + 1, k + 1))
        A[:m, :k] = L
        A[:m, k] = n
        A[m, k] = 1.0
        b = np.concatenate([rhs, [cap]])
        try:
            sol = clarabel.DefaultSolver(sp.csc_matrix((k + 1, k + 1)), c, sp.csc_matrix(A), b,
                                         [clarabel.NonnegativeConeT(m + 1)], settings).solve()
        except Exception as exc:  # pragma: no cover - backend failure
            raise SolverError(f"Clarabel failed on the Chebyshev-centre LP ({k} variables): {exc}") from exc
        status = str(sol.status)
        if status in ("Solved", "AlmostSolved"):
            x = np.asarray(sol.x, dtype=float)
            return x[:k], float(x[k])
        # rare numerical trouble: the simplex method decides the LP exactly
        return chebyshev_centre(L, rhs, n, solver="highs")
    if solver == "highs":
        from scipy.optimize import linprog

        res = linprog(c, A_ub=np.column_stack([L, n]), b_ub=rhs,
                      bounds=[(None, None)] * k + [(None, cap)], method="highs")
        if res.status != 0:
            raise SolverError(f"HiGHS failed on the Chebyshev-centre LP ({k} variables): {res.message}")
        return np.asarray(res.x[:k], dtype=float), float(res.x[k])
    raise ModelError(f"solver: expected one of {LP_SOLVERS} for the Chebyshev-centre LP of method 'svd', "
                     f"got {solver!r}")


def analytic_centre(L: np.ndarray, rhs: np.ndarray, start: np.ndarray, *, tol: float = 1e-13,
                    max_iter: int = 100) -> tuple[np.ndarray, int]:
    """Analytic centre of ``{w : L w <= rhs}``: the maximiser of ``sum_i log(rhs_i - L_i w)``.

    Damped Newton's method on the barrier ``phi(w) = -sum log s_i``, ``s = rhs - L w``, with a
    backtracking (Armijo) line search that keeps every slack positive. Stops when half the
    squared Newton decrement is below ``tol`` (the quadratic convergence region), after one
    last full step: the centre is then accurate to about ``tol`` in the barrier's metric.

    Parameters
    ----------
    L : (m, k) array
        Must have full column rank (a bounded polytope).
    rhs : (m,) array
    start : (k,) array
        A strictly feasible point (e.g. the Chebyshev centre).
    tol : float
    max_iter : int

    Returns
    -------
    centre : (k,) array
        Strictly feasible.
    iterations : int

    Raises
    ------
    ModelError
        If ``start`` is not strictly feasible.
    SolverError
        If the barrier Hessian is singular (unbounded polytope) or Newton's method does not
        converge in ``max_iter`` steps.
    """
    w = np.array(start, dtype=float)
    s = rhs - L @ w
    if L.shape[0] == 0 or not np.all(s > 0):
        raise ModelError("start: expected a strictly feasible point of L w <= rhs for the analytic centre")
    phi = -float(np.sum(np.log(s)))
    for it in range(max_iter):
        inv = 1.0 / s
        grad = L.T @ inv
        hess = (L * (inv * inv)[:, None]).T @ L
        try:
            step = -np.linalg.solve(hess, grad)
        except np.linalg.LinAlgError as exc:
            raise SolverError("analytic centre: the barrier Hessian is singular (is (17) unbounded?); "
                              "use interior='chebyshev'") from exc
        dec2 = float(-grad @ step)
        if dec2 / 2.0 <= tol:
            # decrement < 1: the full step stays inside (self-concordance) and squares the error
            w_new = w + step
            return (w_new, it + 1) if np.all(rhs - L @ w_new > 0) else (w, it)
        Ld = L @ step
        out = Ld > 0
        t = min(1.0, 0.99 * float(np.min(s[out] / Ld[out]))) if np.any(out) else 1.0
        while True:
            s_new = s - t * Ld
            if np.all(s_new > 0):
                phi_new = -float(np.sum(np.log(s_new)))
                if phi_new <= phi - 0.25 * t * dec2:
                    break
            t *= 0.5
            if t < 1e-14:  # no progress possible: already at the centre to rounding
                return w, it
        w, s, phi = w + t * step, s_new, phi_new
    raise SolverError(f"analytic centre: Newton's method did not converge in {max_iter} steps")


# -------------------------------------------------------------------------------------------
# step (1b)-(1c): the component path
# -------------------------------------------------------------------------------------------
def svd_path(S: np.ndarray, V: np.ndarray, q: np.ndarray, L: np.ndarray, rhs: np.ndarray,
             ubar: np.ndarray) -> tuple[np.ndarray, int, float, tuple[float, ...]]:
    """Steps (1b)-(1c): add the components of the unconstrained optimum from ``ubar``.

    Parameters
    ----------
    S, V : (k,), (k, k) arrays
        ``H = V diag(S) V'`` (18), ``S`` decreasing and positive.
    q : (k,) array
        Linear term ``F theta + a`` of (16).
    L, rhs : (m, k), (m,) arrays
        Constraints (17) as ``L w <= rhs`` (``rhs = W - J theta``).
    ubar : (k,) array
        A feasible (interior) point of (17), step (1a).

    Returns
    -------
    w : (k,) array
        ``u_{r,alpha} = ubar + sum_{j<=r} v_j c_j + alpha v_{r+1} c_{r+1}`` (0-based: the
        components ``0 .. r-1`` in full, ``alpha`` of component ``r``) with
        ``c = V'(u_UC - ubar)`` and ``u_UC = -V S^{-1} V' q`` (19).
    r : int
        Index (0-based) of the component where the path stopped; ``k - 1`` with ``alpha = 1``
        when every component was taken in full (then ``w = u_UC``).
    alpha : float
        Step in ``[0, 1]`` along component ``r``; the largest keeping (17), by a ratio test.
    alphas : tuple of float
        The step of every component tried, ``(1, ..., 1, alpha)``.

    Notes
    -----
    The ratio test at component ``j`` with direction ``d = v_j c_j`` from the feasible point
    ``p`` is ``alpha = min(1, min_{i : L_i d > 0} (rhs_i - L_i p) / (L_i d))`` with the slacks
    clipped at zero. It is exact: the result satisfies (17) up to rounding.
    """
    k = S.size
    if k == 0:
        return np.zeros(0), -1, 1.0, ()
    u_uc = -V @ ((V.T @ q) / S)
    c = V.T @ (u_uc - ubar)
    p = np.array(ubar, dtype=float)
    norms = np.linalg.norm(L, axis=1)
    alphas: list[float] = []
    for j in range(k):
        d = V[:, j] * c[j]
        g = L @ d
        slack = np.maximum(rhs - L @ p, 0.0)
        moving = g > _DIRECTION_TOL * norms * np.linalg.norm(d)
        alpha = float(min(1.0, np.min(slack[moving] / g[moving], initial=np.inf)))
        alphas.append(alpha)
        if alpha < 1.0:
            return p + alpha * d, j, alpha, tuple(alphas)
        p = p + d
    return p, k - 1, 1.0, tuple(alphas)


# -------------------------------------------------------------------------------------------
# one sequence, and the method
# -------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Candidate:
    data: SVDSequence
    w: np.ndarray
    value: float
    radius: float
    r: int
    alpha: float
    alphas: tuple[float, ...]


def _interior(data: SVDSequence, theta: np.ndarray, min_radius: float, solver: str,
              rule: str) -> tuple[np.ndarray, float] | None:
    """Step (1a) for one sequence: ``(ubar, chebyshev_radius)``, or None if not admissible."""
    qp = data.qp
    if not qp.admits(theta):
        return None
    rhs = qp.rhs(theta)
    if qp.n_free == 0:
        ok = bool(np.all(rhs >= -1e-9 * (1.0 + np.abs(rhs))))
        return (np.zeros(0), np.inf) if ok else None
    centre, radius = chebyshev_centre(qp.L, rhs, data.row_norms, solver)
    if not radius > min_radius:
        return None
    if not np.all(rhs - qp.L @ centre > 0):
        return None  # a radius at the solver's tolerance (min_radius ~ 0): no usable interior point
    if rule == "analytic":
        centre, _ = analytic_centre(qp.L, rhs, centre)
    return centre, radius


def _construct(data: SVDSequence, theta: np.ndarray, min_radius: float, solver: str,
               rule: str) -> _Candidate | None:
    """Step (1) for one sequence: the SVD vector and its value, or None if not admissible."""
    inner = _interior(data, theta, min_radius, solver, rule)
    if inner is None:
        return None
    ubar, radius = inner
    qp = data.qp
    w, r, alpha, alphas = svd_path(data.S, data.V, qp.linear_term(theta), qp.L, qp.rhs(theta), ubar)
    return _Candidate(data, w, qp.value(w, theta), radius, r, alpha, alphas)


def _resolve(problem: HorizonProblem, solver: str | None,
             options: dict) -> tuple[HorizonProblem, str, float, str]:
    check_options("svd", options, _OPTIONS)
    rule = options.get("interior", INTERIOR_RULES[0])
    if rule not in INTERIOR_RULES:
        raise ModelError(f"interior: expected one of {INTERIOR_RULES} (the interior point of step (1a)), "
                         f"got {rule!r}")
    solver = "clarabel" if solver is None else solver
    if solver not in LP_SOLVERS:
        raise ModelError(f"solver: expected one of {LP_SOLVERS} (the Chebyshev-centre LP) for method 'svd', "
                         f"got {solver!r}")
    min_radius = as_scalar(options.get("min_radius", MIN_RADIUS), "min_radius", nonnegative=True)
    return svd_problem(problem, options.get("no_deadzone")), solver, min_radius, rule


def prepare(problem: HorizonProblem, solver: str | None = None, **options) -> HorizonProblem:
    """Validate the options of method 'svd' and build its state-independent data once.

    Returns the problem the construction runs over (:func:`svd_problem`), with its condensed
    QPs and SVDs (18) cached (:func:`sequence_data`), so that later solves only do the
    state-dependent work. Raises :class:`ModelError` for a bad option.
    """
    work, _, _, _ = _resolve(problem, solver, options)
    sequence_data(work)
    return work


def solve_svd(problem: HorizonProblem, theta: np.ndarray, solver: str | None = None,
              time_limit: float | None = None, **options) -> Solution:
    """The SVD control vector construction, steps (1)-(2) of Section 3 (suboptimal).

    Parameters
    ----------
    problem : HorizonProblem
        If its last mode may be the dead zone, the construction runs over
        ``problem.restricted()`` (see the module notes), cached in
        ``problem.cache["svd_restricted"]``.
    theta : (1 + nx,) array
        ``[u_{-1}; x_0]`` (:meth:`HorizonProblem.theta`).
    solver : {'clarabel', 'highs'}, default 'clarabel'
        LP backend of the Chebyshev centre (step (1a)).
    interior : {'analytic', 'chebyshev'}, default 'analytic'
        The interior point ``ubar`` of step (1a) (module notes).
    no_deadzone : bool, optional
        Passed to :meth:`HorizonProblem.restricted` (default: the paper's rule).
    min_radius : float, default 1e-8
        A sequence is admissible when the Chebyshev radius of (17) exceeds this.
    time_limit : float, optional
        Seconds. When it runs out the best sequence so far is returned with status
        'user_limit'; :class:`SolverError` if no admissible sequence was found yet.

    Returns
    -------
    Solution
        Status 'feasible'; ``inputs`` the full sequence (21), the last input from (15);
        ``cost`` V_N of (13) re-simulated through the true system; ``n_sequences`` the
        sequences of the restricted set, ``n_pruned`` the non-admissible ones, ``n_qp`` the
        admissible ones evaluated (no QP is solved). ``extra``: ``interior`` (the rule),
        ``lp_solver``, ``radius`` (Chebyshev radius of the winner's (17)), ``r`` and ``alpha`` (where its path
        stopped, 0-based component index), ``alphas`` (its steps), ``unconstrained`` (every
        alpha = 1: the winner is its sequence's unconstrained optimum), ``qp_value`` (its V_s of
        step (1d)), ``values`` (V_s of every admissible sequence, keyed by the 1-based mode
        string), ``n_sequences_problem`` (sequences of the problem handed in).

    Raises
    ------
    InfeasibleError
        If no sequence is admissible (``zeta`` not in Z_N of Definition 1).
    """
    work, solver, min_radius, rule = _resolve(problem, solver, options)
    if time_limit is not None:
        time_limit = as_scalar(time_limit, "time_limit", positive=True)
    data = sequence_data(work)  # model building, excluded from the timing
    t0 = time.perf_counter()
    best: _Candidate | None = None
    values: dict[str, float] = {}
    n_pruned = 0
    timed_out = False
    for item in data:
        if time_limit is not None and time.perf_counter() - t0 > time_limit:
            timed_out = True
            break
        cand = _construct(item, theta, min_radius, solver, rule)
        if cand is None:
            n_pruned += 1
            continue
        values["".join(str(s + 1) for s in item.qp.sequence)] = cand.value
        if best is None or cand.value < best.value:
            best = cand
    elapsed = time.perf_counter() - t0
    if best is None and timed_out:
        raise SolverError(f"svd found no admissible sequence within time_limit = {time_limit:g} s")
    if best is None:
        raise_infeasible(work, theta, f"no admissible SVD sequence: none of the {len(data)} restricted mode "
                                      f"sequences has an interior point of (17) (Chebyshev radius > "
                                      f"{min_radius:g}), so zeta is not in Z_N (Definition 1)")
    qp = best.data.qp
    extra = {"interior": rule, "lp_solver": solver, "radius": best.radius, "r": best.r,
             "alpha": best.alpha, "alphas": best.alphas, "unconstrained": all(a == 1.0 for a in best.alphas),
             "qp_value": best.value, "values": values, "n_sequences_problem": problem.n_sequences}
    return finish(work, theta, qp.inputs(best.w, theta), qp.sequence, method="svd", solver=solver,
                  status="user_limit" if timed_out else "feasible", solve_time=elapsed,
                  n_sequences=len(data), n_pruned=n_pruned, n_qp=len(values), extra=extra)


# -------------------------------------------------------------------------------------------
# the admissible set Z_N (Definition 1)
# -------------------------------------------------------------------------------------------
def is_admissible(problem: HorizonProblem, x0, u_prev: float = 0.0, *, solver: str | None = None,
                  **options) -> bool:
    """Whether ``zeta = [u_prev; x0]`` is in the admissible set Z_N of Definition 1.

    ``zeta`` is admissible when the SVD construction (21) exists, i.e. when some sequence of
    the restricted set (:func:`svd_problem`) has an interior point of (17) (Chebyshev radius
    above ``min_radius``). Stops at the first such sequence.

    Parameters
    ----------
    problem : HorizonProblem
    x0 : (nx,) array_like
    u_prev : float
    solver, **options
        As for :func:`solve_svd` (``no_deadzone``, ``min_radius``).
    """
    work, solver, min_radius, _ = _resolve(problem, solver, options)
    theta = work.theta(x0, u_prev)
    # the interior rule does not change admissibility: only the Chebyshev radius decides it
    return any(_interior(item, theta, min_radius, solver, "chebyshev") is not None
               for item in sequence_data(work))


def _axis(problem: HorizonProblem, axis) -> int:
    """Index of ``axis`` in ``zeta = [u_prev; x]``: 'u_prev', a state name, or a state index."""
    names = problem.system.state_names
    if isinstance(axis, str):
        if axis == "u_prev":
            return 0
        if axis in names:
            return 1 + names.index(axis)
        raise ModelError(f"axes: expected 'u_prev', one of the state names {list(names)} or a state index, "
                         f"got {axis!r}")
    is_int = isinstance(axis, (int, np.integer)) and not isinstance(axis, (bool, np.bool_))
    if not is_int or not 0 <= axis < len(names):
        raise ModelError(f"axes: expected a state index in 0..{len(names) - 1}, 'u_prev' or a state name, "
                         f"got {axis!r}")
    return 1 + int(axis)


def admissible_map(problem: HorizonProblem, grid_a: Sequence[float], grid_b: Sequence[float],
                   axes: tuple = ("u_prev", "z"), base_x0=None, u_prev: float = 0.0, *,
                   solver: str | None = None, **options) -> np.ndarray:
    """Z_N (Definition 1) over a 2-D slice of ``zeta = [u_prev; x]``, for a plot.

    Parameters
    ----------
    problem : HorizonProblem
    grid_a, grid_b : 1-D array_like
        Values of the first and second coordinate of the slice.
    axes : pair of (int | str)
        The two coordinates varied: a state index into ``x`` (0 = ``z`` for the backlash), a
        state name (``'z'``, ``'xi1'``, ...) or ``'u_prev'``. Default ``('u_prev', 'z')``: for
        the backlash, (17) involves only the inputs and ``z`` (rate limit (10), regions (6),
        terminal constraint (12)), so Z_N is a cylinder over ``xi`` and a slice in ``xi`` is
        all True or all False.
    base_x0 : (nx,) array_like, optional
        The other state components (default zeros).
    u_prev : float
        ``u_{-1}`` when it is not an axis.
    solver, **options
        As for :func:`solve_svd`.

    Returns
    -------
    (len(grid_a), len(grid_b)) bool array
        ``out[i, j]`` is whether the point with ``axes[0] = grid_a[i]``, ``axes[1] = grid_b[j]``
        is admissible (``matplotlib``: ``pcolormesh(grid_a, grid_b, out.T)``).

    Notes
    -----
    One :func:`is_admissible` per grid point: an admissible point usually stops at the first
    sequences, a non-admissible one solves one LP per sequence (a 25 x 25 grid of the N = 5
    example over ``(u_prev, z)`` takes about 10 s).
    """
    if len(axes) != 2:
        raise ModelError(f"axes: expected two coordinates, got {axes!r}")
    ia, ib = _axis(problem, axes[0]), _axis(problem, axes[1])
    if ia == ib:
        raise ModelError(f"axes: expected two different coordinates, got {axes!r}")
    nx = problem.system.nx
    base = np.zeros(nx) if base_x0 is None else as_vector(base_x0, "base_x0", nx)
    zeta = np.concatenate([[as_scalar(u_prev, "u_prev")], base])
    ga, gb = as_vector(grid_a, "grid_a"), as_vector(grid_b, "grid_b")
    out = np.zeros((ga.size, gb.size), dtype=bool)
    for i, a in enumerate(ga):
        for j, b in enumerate(gb):
            zeta[ia], zeta[ib] = a, b
            out[i, j] = is_admissible(problem, zeta[1:], zeta[0], solver=solver, **options)
    return out
