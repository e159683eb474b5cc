"""Numerical edge cases: large and small scales, nearly dead-zone-free backlash, ill-conditioning.

For every case each method either returns a correct result (the exact methods agree with each
other and with enumeration, the inputs are feasible through the true backlash, SVD is feasible and
not below the exact optimum) or raises a clear library error (``ModelError``, ``InfeasibleError``,
``SolverError`` with a message); no numpy ``RuntimeWarning`` escapes from a solve.

Where the library is known to be wrong the test is ``xfail(strict=True)`` with the reason; the
tolerances are never loosened to make a case pass.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np
import pytest

import hybridmpc as hm
from hybridmpc.condense import condenser
from hybridmpc.examples import seron2005, seron2005_plant

REL = 1e-6
CLEAR_ERRORS = (hm.ModelError, hm.InfeasibleError, hm.SolverError)
#: 'miqp' is slow (CVXPY + SCIP): used on the cases marked for it, with a time limit
MIQP_TIME_LIMIT = 10.0


# ----------------------------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------------------------
def _numpy_warnings(caught):
    """Warnings a solve must not leak: every RuntimeWarning, and anything raised inside numpy/scipy."""
    return [w for w in caught if issubclass(w.category, RuntimeWarning)
            or "/numpy/" in str(w.filename) or "/scipy/" in str(w.filename)]


def solve_quietly(problem, x0, u_prev, method, **options):
    """The Solution or the library error of one solve, with every warning recorded and checked.

    Any exception that is not a library error (``LinAlgError``, ``ZeroDivisionError``, a bare
    ``ValueError`` ...) propagates and fails the test; a library error must carry a message.
    """
    if method == "miqp":
        options.setdefault("time_limit", MIQP_TIME_LIMIT)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            out = problem.solve(x0, u_prev, method=method, **options)
        except CLEAR_ERRORS as exc:
            assert str(exc).strip(), f"{method}: {type(exc).__name__} without a message"
            out = exc
    leaked = _numpy_warnings(caught)
    assert not leaked, f"{method}: numpy warnings escaped: {[f'{w.category.__name__}: {w.message}' for w in leaked]}"
    return out


def assert_feasible(problem, x0, u_prev, sol):
    ev = problem.evaluate(x0, u_prev, sol.inputs)
    tol = problem.feasibility_tol(x0, u_prev)
    assert ev.violation <= tol, f"{sol.method}: violation {ev.violation:.3g} > {tol:.3g}"
    assert np.all(np.isfinite(sol.inputs)) and np.isfinite(sol.cost)
    assert ev.cost == pytest.approx(sol.cost, rel=1e-9, abs=1e-300)


@dataclass
class Outcomes:
    exact: dict = field(default_factory=dict)   # method -> Solution or error
    svd: object = None

    @property
    def solved(self):
        return {m: s for m, s in self.exact.items() if isinstance(s, hm.Solution)}

    @property
    def best(self):
        return min(s.cost for s in self.solved.values())


def check_case(problem, x0, u_prev, methods=("enumerate", "bnb"), expect="solved", reference=None):
    """Run ``methods`` and 'svd' and check: correct results, or a clear error.

    expect : 'solved' (some exact method must solve it, every exact Solution agrees with the others
        -- and with ``reference``, a cost known independently -- and is feasible; an exact
        method may instead raise SolverError, never InfeasibleError) or 'infeasible' (every method
        raises InfeasibleError).
    """
    out = Outcomes()
    for method in methods:
        out.exact[method] = solve_quietly(problem, x0, u_prev, method)
    out.svd = solve_quietly(problem, x0, u_prev, "svd")
    if expect == "infeasible":
        for method, res in list(out.exact.items()) + [("svd", out.svd)]:
            assert isinstance(res, hm.InfeasibleError), f"{method}: expected InfeasibleError, got {res!r}"
        return out
    solved = out.solved
    assert solved, f"no exact method solved it: {out.exact}"
    for method, res in out.exact.items():
        assert not isinstance(res, (hm.InfeasibleError, hm.ModelError)), \
            f"{method} raised {type(res).__name__} on a feasible problem: {res}"
    for method, sol in solved.items():
        assert sol.status in ("optimal", "user_limit"), (method, sol.status)
        assert_feasible(problem, x0, u_prev, sol)
    best = out.best if reference is None else reference
    for method, sol in solved.items():
        assert sol.cost == pytest.approx(best, rel=REL), \
            f"{method}: cost {sol.cost!r}, {'reference' if reference is not None else 'best exact'} {best!r}"
    if isinstance(out.svd, hm.Solution):
        assert_feasible(problem, x0, u_prev, out.svd)
        assert out.svd.cost >= best * (1 - REL), (out.svd.cost, best)
    else:
        assert isinstance(out.svd, hm.InfeasibleError), f"svd: {out.svd!r}"
    return out


def backlash_problem(N=3, m=1.0, r=0.3, l=-0.3, Q=None, R=0.01, rate=1.0, plant=None, bounds=None):
    system = hm.BacklashSystem(plant or seron2005_plant(), hm.Backlash(m, r, l))
    return hm.HorizonProblem(system, N, np.eye(3) if Q is None else Q, R, rate, bounds)


def scaled(s, N=3):
    """The Section 4 problem in units scaled by s: u, z, xi, r, l, Delta all times s (m, A, B, Q, R fixed).

    The optimal value scales exactly as s^2: V(s theta) = s^2 V(theta).
    """
    return backlash_problem(N=N, r=0.3 * s, l=-0.3 * s, rate=1.0 * s)


def max_condition(problem):
    """Largest condition number of the Hessians H of (16) over the mode sequences."""
    conds = [np.linalg.cond(condenser(problem).qp(seq).H) for seq in condenser(problem).sequences()
             if condenser(problem).qp(seq).n_free]
    return max(conds)


# ----------------------------------------------------------------------------------------------
# large and small scales, weights, widths: correct results or a clear error
# ----------------------------------------------------------------------------------------------
X0 = np.array([0.1, 1.0, 1.0])

CASES = {
    # large scales
    "states 1e3": (lambda: seron2005(3), np.array([0.0, 1e3, 1e3]), 0.0),
    "states 1e3, z0 and u_prev 1e3, rate 1e3": (lambda: seron2005(3, rate_limit=1e3),
                                                np.array([1e3, 1e3, -1e3]), 1e3),
    "states 1e6": (lambda: seron2005(3), np.array([0.0, 1e6, -1e6]), 0.0),
    "horizon 5, states 1e3": (lambda: seron2005(5), np.array([-0.2, 1e3, -5e2]), 0.1),
    # small scales
    "backlash width 1e-4": (lambda: backlash_problem(r=5e-5, l=-5e-5), X0, 0.0),
    "backlash width 1e-4, rate 1e-4, states 1e-3": (lambda: backlash_problem(r=5e-5, l=-5e-5, rate=1e-4),
                                                     np.array([1e-5, 1e-3, 1e-3]), 0.0),
    "states 1e-8": (lambda: seron2005(3), np.array([0.0, 1e-8, -1e-8]), 0.0),
    "near rest, z0 = -1e-7, xi0 = 1e-3": (lambda: seron2005(3), np.array([-1e-7, 1e-3, 1e-3]), 0.0),
    "origin": (lambda: seron2005(3), np.zeros(3), 0.0),
    # input weight
    "R = 1e-6": (lambda: seron2005(3, R=1e-6), X0, 0.0),
    "R = 1e2": (lambda: seron2005(3, R=1e2), X0, 0.0),
    "R = 1e-6, states 1e3": (lambda: seron2005(3, R=1e-6), np.array([0.0, 1e3, 1e3]), 0.0),
    # nearly dead-zone-free backlash
    "width 2e-9": (lambda: backlash_problem(r=1e-9, l=-1e-9), X0, 0.0),
    "width 2e-12": (lambda: backlash_problem(r=1e-12, l=-1e-12), X0, 0.0),
    "asymmetric width 1e-9 + 1": (lambda: backlash_problem(r=1e-9, l=-1.0), X0, 0.0),
    # ill-conditioned Hessians and weights
    "Q = diag(1e6, 1, 1e-6)": (lambda: seron2005(3, Q=np.diag([1e6, 1.0, 1e-6])), X0, 0.0),
    "Q = 1e4 I, R = 1e-6": (lambda: seron2005(3, Q=1e4 * np.eye(3), R=1e-6), X0, 0.0),
    "Q = 0 (H = R I, P = 0)": (lambda: seron2005(3, Q=np.zeros((3, 3))), X0, 0.0),
    "slope 1e3": (lambda: backlash_problem(m=1e3), X0, 0.0),
    "slope 1e-3": (lambda: backlash_problem(m=1e-3), np.array([1e-4, 1.0, 1.0]), 0.0),
    "plant pole 0.9999 (Pbar ~ 5e3)": (lambda: backlash_problem(plant=hm.LinearPlant([[0.9999, 0], [0, 0.5]], [1, 1])),
                                       X0, 0.0),
    "plant poles 0.99999 e^(+-0.1i)": (lambda: backlash_problem(plant=hm.LinearPlant(
        0.99999 * np.array([[np.cos(0.1), -np.sin(0.1)], [np.sin(0.1), np.cos(0.1)]]), [1, 0])), X0, 0.0),
    # degenerate feasible sets
    "u_prev at the edge of the reachable set": (lambda: seron2005(2), np.array([0.0, 1.0, 1.0]), -0.3 + 2.0),
    "z0 on the boundary of region 3": (lambda: seron2005(2), np.array([0.2, 1.0, 1.0]), 0.5),
    "input bounds = {l}": (lambda: seron2005(3, input_bounds=(-0.3, -0.3)), X0, -0.3),
    "large scale 1e5 (all units)": (lambda: scaled(1e5), X0 * 1e5, 0.05 * 1e5),
    # an optimum of 0 next to one of 1e-8 (found by the slow profile of tests/test_properties.py)
    "costs 1e-8: Q = 0, r = 1e-3, u_prev on the rate limit": (
        lambda: backlash_problem(N=2, r=1e-3, l=-1.0, Q=np.zeros((3, 3)),
                                 plant=hm.LinearPlant(np.zeros((2, 2)), [1.0, 0.0])), np.zeros(3), 1.0),
}
MIQP_CASES = {"states 1e3", "R = 1e2", "width 2e-9", "Q = 1e4 I, R = 1e-6",
              "costs 1e-8: Q = 0, r = 1e-3, u_prev on the rate limit"}


#: cases the library gets wrong (strict xfail, with the reason); none at the moment: the bnb
#: all-dead-zone bug of the near-rest case was fixed in ba79ab9, SCIP's 'optimal' at cost 1e-8
#: where 0 is reachable ("costs 1e-8") by 'miqp''s re-solve at the cost's scale (RESCALE_BELOW)
XFAIL_CASES: dict[str, str] = {}


def _case_params():
    for name in CASES:
        marks = [pytest.mark.xfail(strict=True, raises=AssertionError, reason=XFAIL_CASES[name])] \
            if name in XFAIL_CASES else []
        yield pytest.param(name, marks=marks, id=name)


@pytest.mark.parametrize("name", list(_case_params()))
def test_correct_result_or_clear_error(name):
    make, x0, u_prev = CASES[name]
    problem = make()
    methods = ("enumerate", "bnb") + (("miqp",) if name in MIQP_CASES else ())
    check_case(problem, x0, u_prev, methods)


def test_the_ill_conditioned_cases_are_ill_conditioned():
    """The Hessians of (16) in the 'ill-conditioned' cases really are (cond >= 1e7)."""
    for name in ("Q = diag(1e6, 1, 1e-6)", "Q = 1e4 I, R = 1e-6", "R = 1e-6", "slope 1e3"):
        assert max_condition(CASES[name][0]()) >= 1e7, name
    assert max_condition(seron2005(3)) < 1e5


INFEASIBLE = {
    "u_prev 1e3 (rate limit 1)": (lambda: seron2005(3), np.array([0.0, 1.0, 1.0]), 1e3,
                                  r"cannot bring u into \[l, r\]"),
    "u_prev -1e3 (rate limit 1)": (lambda: seron2005(3), np.array([0.0, 1.0, 1.0]), -1e3,
                                   r"cannot bring u into \[l, r\]"),
    "u_prev just past the reachable set": (lambda: seron2005(2), np.array([0.0, 1.0, 1.0]), -0.3 + 2.0 + 1e-3,
                                           r"rate limit"),
    "width 1e-4, rate 1e-5, u_prev 1e-3": (lambda: backlash_problem(r=5e-5, l=-5e-5, rate=1e-5),
                                           np.array([0.0, 1.0, 1.0]), 1e-3, r"cannot bring u into \[l, r\]"),
}


@pytest.mark.parametrize("name", list(INFEASIBLE))
def test_infeasible_states_raise_a_clear_error(name):
    make, x0, u_prev, match = INFEASIBLE[name]
    problem = make()
    out = check_case(problem, x0, u_prev, ("enumerate", "bnb", "miqp"), expect="infeasible")
    for res in list(out.exact.values()) + [out.svd]:
        assert res.u_prev == pytest.approx(u_prev) and np.allclose(res.x0, x0)
        assert "rate limit" in str(res) and f"u_prev = {u_prev:g}" in str(res)
    import re

    assert re.search(match, str(out.exact["enumerate"])), str(out.exact["enumerate"])


# ----------------------------------------------------------------------------------------------
# scale invariance: V(s * data) = s^2 V(data)
# ----------------------------------------------------------------------------------------------
STATES = [(np.array([0.1, 1.0, 1.0]), 0.05), (np.array([-0.3, -1.5, 0.7]), 0.2), (np.array([0.4, 0.2, -1.9]), -0.4)]


@pytest.fixture(scope="module")
def unit_costs():
    problem = scaled(1.0)
    return [problem.solve(x0, u_prev, method="bnb").cost for x0, u_prev in STATES]


def _scale_params():
    for s in (1e-2, 1e2, 1e3, 1e4):
        for method in ("enumerate", "bnb", "svd"):
            yield pytest.param(s, method, id=f"{method}-s={s:g}")
    yield pytest.param(1e-4, "bnb", id="bnb-s=1e-4")
    yield pytest.param(1e-4, "svd", id="svd-s=1e-4")
    yield pytest.param(1e-6, "svd", id="svd-s=1e-6")
    yield pytest.param(1e5, "bnb", id="bnb-s=1e5")
    yield pytest.param(1e5, "svd", id="svd-s=1e5")
    yield pytest.param(1e-4, "enumerate", id="enumerate-s=1e-4")
    yield pytest.param(1e-6, "bnb", id="bnb-s=1e-6")
    yield pytest.param(1e-6, "enumerate", id="enumerate-s=1e-6")
    yield pytest.param(1e5, "enumerate", id="enumerate-s=1e5")
    yield pytest.param(1e8, "enumerate", id="enumerate-s=1e8")
    yield pytest.param(1e8, "bnb", id="bnb-s=1e8")


@pytest.mark.parametrize("s, method", list(_scale_params()))
def test_scale_invariance(s, method, unit_costs):
    """Scaling every unit by s scales the optimum by s^2 (SVD's value too: its construction is
    scale invariant); every method is checked against the solver-independent value s^2 V(1)."""
    problem = scaled(s)
    ref_problem = scaled(1.0)
    for (x0, u_prev), c1 in zip(STATES, unit_costs):
        sol = solve_quietly(problem, x0 * s, u_prev * s, method)
        assert isinstance(sol, hm.Solution), f"s = {s:g}: {sol!r}"
        assert_feasible(problem, x0 * s, u_prev * s, sol)
        if method == "svd":
            c1 = ref_problem.solve(x0, u_prev, method="svd").cost
        assert sol.cost / s ** 2 == pytest.approx(c1, rel=REL), (s, x0, sol.cost / s ** 2, c1)


@pytest.mark.parametrize("s", [
    pytest.param(1e2, id="s=1e2"),
    pytest.param(1e-4, id="s=1e-4"),
])
def test_scale_invariance_miqp(s, unit_costs):
    problem = scaled(s)
    x0, u_prev = STATES[0]
    sol = solve_quietly(problem, x0 * s, u_prev * s, "miqp")
    assert isinstance(sol, hm.Solution), f"s = {s:g}: {sol!r}"
    assert_feasible(problem, x0 * s, u_prev * s, sol)
    assert sol.cost / s ** 2 == pytest.approx(unit_costs[0], rel=REL)


# ----------------------------------------------------------------------------------------------
# nearly dead-zone-free backlash: the optimum tends to the linear problem's
# ----------------------------------------------------------------------------------------------
def _linear_limit_cost(problem, x0, u_prev):
    """min (13) with v = m u (a zero-width backlash), |du| <= Delta and u_{N-1} = 0 (z_N = 0), by CVXPY."""
    import cvxpy as cp

    sys = problem.system
    m, A, B = sys.backlash.slope, sys.plant.A, sys.plant.B
    N, Q, R, P = problem.horizon, problem.Q, problem.R, problem.P
    u = cp.Variable(N)
    cost = 0
    x = x0
    for j in range(N):
        cost += cp.quad_form(x, Q) + R * cp.square(u[j])
        v = m * u[j]
        x = cp.hstack([v, A @ x[1:] + B * v])
    cost += cp.quad_form(x, P)
    du = cp.hstack([u[0] - u_prev, u[1:] - u[:-1]]) if N > 1 else u[0] - u_prev
    prob = cp.Problem(cp.Minimize(cost), [cp.abs(du) <= problem.rate_limit, u[N - 1] == 0])
    prob.solve(solver="CLARABEL")
    assert prob.status == "optimal"
    return float(prob.value)


@pytest.mark.parametrize("eps", [1e-6, 1e-9, 1e-12])
def test_vanishing_deadzone_tends_to_the_linear_problem(eps):
    x0, u_prev = np.array([0.0, 1.0, 1.0]), 0.0  # z0 = 0: the z-cost of the first stage is the same
    problem = backlash_problem(r=eps, l=-eps)
    linear = _linear_limit_cost(problem, x0, u_prev)
    out = check_case(problem, x0, u_prev)
    # |V_eps - V_0| = O(eps): the backlash moves v by at most m * eps per stage
    for sol in out.solved.values():
        assert sol.cost == pytest.approx(linear, rel=1e-6, abs=1e3 * eps), (eps, sol.cost, linear)


# ----------------------------------------------------------------------------------------------
# time limits on a hard instance
# ----------------------------------------------------------------------------------------------
def test_miqp_ill_conditioned_weights_with_a_time_limit():
    """SCIP does not close its 1e-9 gap on Q = diag(1e6, 1, 1e-6) (N = 3; measured: no answer in
    5 minutes without a time limit); with ``time_limit`` the best sequence comes back, flagged."""
    problem = seron2005(3, Q=np.diag([1e6, 1.0, 1e-6]))
    exact = problem.solve(X0, 0.0, method="bnb")
    sol = solve_quietly(problem, X0, 0.0, "miqp", time_limit=2.0)
    if isinstance(sol, hm.SolverError):
        assert "no" in str(sol) or "time" in str(sol)
        return
    assert isinstance(sol, hm.Solution), sol
    assert sol.status in ("optimal", "user_limit")
    assert_feasible(problem, X0, 0.0, sol)
    assert sol.cost >= exact.cost * (1 - REL)
    if sol.status == "optimal":
        assert sol.cost == pytest.approx(exact.cost, rel=REL)


# ----------------------------------------------------------------------------------------------
# no warnings from numpy in a solve, including the degenerate ones
# ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("method", ["enumerate", "bnb", "svd"])
def test_no_numpy_warnings_on_degenerate_states(method):
    """Origin, one-point feasible sets, exact region boundaries, zero weights, N = 1."""
    cases = [
        (seron2005(1), np.zeros(3), 0.0),
        (seron2005(3), np.zeros(3), 0.0),
        (seron2005(2), np.array([0.0, 1.0, 1.0]), 1.7),          # u_0 = 0.7, u_1 = -0.3: one point
        (seron2005(2), np.array([0.3, 0.0, 0.0]), 0.6),          # z0 = m (u_prev - r)
        (seron2005(3, Q=np.zeros((3, 3))), np.array([0.1, 1.0, 1.0]), 0.0),
        (seron2005(3, R=1e-6), np.array([1e3, -1e3, 1e3]), 1e3 - 2.0),
    ]
    for problem, x0, u_prev in cases:
        with warnings.catch_warnings():
            warnings.simplefilter("error", RuntimeWarning)  # a warning inside the library fails here
            res = solve_quietly(problem, x0, u_prev, method)
        assert isinstance(res, (hm.Solution, hm.InfeasibleError)), res
        if isinstance(res, hm.Solution):
            assert_feasible(problem, x0, u_prev, res)


def test_no_runtime_warning_in_a_batch_of_ill_conditioned_solves():
    """Recorded with catch_warnings(record=True): no RuntimeWarning in a batch of solves."""
    problem = seron2005(3, R=1e-6, Q=np.diag([1e6, 1.0, 1e-6]))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for x0 in (np.zeros(3), X0, 1e3 * X0, 1e-8 * X0):
            for method in ("enumerate", "bnb", "svd"):
                try:
                    problem.solve(x0, 0.0, method=method)
                except hm.InfeasibleError:
                    pass
    assert not [w for w in caught if issubclass(w.category, RuntimeWarning)], [str(w.message) for w in caught]


def test_miqp_solves_again_at_the_scale_of_a_tiny_cost():
    """Below RESCALE_BELOW 'miqp' solves the MIQP again with its cost scaled to 1 at its answer
    (SCIP's absolute tolerances had left it at 1e-8 on the "costs 1e-8" case, where 0 is
    reachable); above it, one solve."""
    from hybridmpc.methods import miqp

    make, x0, u_prev = CASES["costs 1e-8: Q = 0, r = 1e-3, u_prev on the rate limit"]
    sol = make().solve(x0, u_prev, method="miqp")
    assert sol.cost == 0.0 and sol.modes.tolist() == [2, 2] and sol.extra["rescaled"]
    small = seron2005(3).solve(np.array([0.0, 1e-3, 1e-3]), 0.0, method="miqp")
    assert small.cost < miqp.RESCALE_BELOW and small.extra["rescaled"]
    assert small.cost == pytest.approx(seron2005(3).solve(np.array([0.0, 1e-3, 1e-3]), 0.0,
                                                          method="enumerate").cost, rel=1e-9)
    assert not seron2005(3).solve(X0, 0.0, method="miqp").extra["rescaled"]


def test_a_failed_rescaled_miqp_is_an_error_unless_the_cost_is_trusted(monkeypatch):
    """Where the re-solve at the cost's scale gives no answer (here: its sequence without a QP),
    'miqp' raises SolverError when the first answer's cost is not below RESCALE_TRUST, and keeps
    the first answer when it is."""
    from hybridmpc.methods import miqp

    make, x0, u_prev = CASES["costs 1e-8: Q = 0, r = 1e-3, u_prev on the rate limit"]
    real, calls = miqp._polish, []

    def polish_once(*args):
        calls.append(1)
        return real(*args) if len(calls) == 1 else None

    monkeypatch.setattr(miqp, "_polish", polish_once)
    with pytest.raises(hm.SolverError, match=r"re-solve with the cost times 1e\+08 failed \(its mode sequence"):
        make().solve(x0, u_prev, method="miqp")
    calls.clear()
    monkeypatch.setattr(miqp, "RESCALE_TRUST", 1e-6)
    sol = make().solve(x0, u_prev, method="miqp")
    # the first answer kept: a sequence SCIP's tolerance cannot tell from the optimum 0 (measured
    # 1e-8 through CVXPY's interface, 2e-8 on SCIP's own model; which one is the solver's choice)
    assert 0.0 < sol.cost < 1e-7 and not sol.extra["rescaled"]


def test_a_rescaled_miqp_keeps_to_the_time_limit(monkeypatch):
    """Under a time limit the re-solve at the cost's scale gets what is left of it; where nothing is
    left, the first answer is not vouched for: status 'user_limit', not 'optimal'."""
    from hybridmpc.methods import miqp

    make, x0, u_prev = CASES["costs 1e-8: Q = 0, r = 1e-3, u_prev on the rate limit"]
    sol = make().solve(x0, u_prev, method="miqp", time_limit=60.0)
    assert sol.status == "optimal" and sol.cost == 0.0 and sol.extra["rescaled"]
    import time
    from types import SimpleNamespace

    calls = []

    def clock():  # miqp's clock: from its third reading on, the first solve took 10 minutes
        calls.append(1)
        return time.perf_counter() + (600.0 if len(calls) > 2 else 0.0)

    monkeypatch.setattr(miqp, "time", SimpleNamespace(perf_counter=clock))
    sol = make().solve(x0, u_prev, method="miqp", time_limit=60.0)
    assert sol.status == "user_limit" and not sol.extra["rescaled"] and 0.0 < sol.cost < 1e-7  # the first answer


# ------------------------------------------------------------------------------------------------
# small answers: Clarabel's absolute tolerance
# ------------------------------------------------------------------------------------------------
def _rotations(horizon: int = 4) -> hm.HorizonProblem:
    """The two-mode example of notebooks/03 (rotations by +-pi/3, x1 = 0 between them)."""
    def rot(a):
        return 0.8 * np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])

    B = np.array([0.0, 1.0])
    modes = [hm.PWAMode(rot(np.pi / 3), B, np.zeros(2), [[-1.0, 0.0]], [0.0], [0.0]),
             hm.PWAMode(rot(-np.pi / 3), B, np.zeros(2), [[1.0, 0.0]], [0.0], [0.0])]
    return hm.HorizonProblem(hm.PWASystem(modes), horizon, np.eye(2), 0.1, rate_limit=1.0, input_bounds=(-1, 1), P=0)


def test_a_small_answer_is_exact_with_clarabel():
    """The notebook's closed loop at step 5 (a state of 6e-5, a cost of 4.8e-9): 'enumerate' with
    Clarabel returned a sequence 4.4e-4 above the optimum as 'optimal' (Clarabel's absolute gap
    test passed early); it now solves small answers again at their own scale (qp.SMALL_ANSWER)."""
    problem = _rotations()
    x0, u_prev = np.array([6.104457435821064e-05, 2.768398453454994e-05]), -0.00026012465575593656
    ref = problem.solve(x0, u_prev, method="enumerate", solver="daqp")
    sol = problem.solve(x0, u_prev, method="enumerate", solver="clarabel")
    assert sol.modes.tolist() == ref.modes.tolist() == [1, 1, 2, 1]
    assert sol.cost == pytest.approx(ref.cost, rel=1e-9)
    assert problem.solve(x0, u_prev, method="bnb").cost == pytest.approx(ref.cost, rel=1e-9)


@pytest.mark.parametrize("k", [2, 3, 4, 5, 6])
def test_states_down_to_1e_6_give_the_same_optimum_from_both_qp_solvers(k):
    problem = _rotations()
    rng = np.random.default_rng(k)
    for _ in range(3):
        x0, u_prev = rng.uniform(-1, 1, 2) * 10.0 ** -k, float(rng.uniform(-1, 1)) * 10.0 ** -k
        ref = problem.solve(x0, u_prev, method="enumerate", solver="daqp")
        sol = problem.solve(x0, u_prev, method="enumerate", solver="clarabel")
        assert sol.cost == pytest.approx(ref.cost, rel=1e-7), (x0, u_prev)


def test_bnb_prunes_relative_to_a_small_cost():
    """The same loop one step on (a state of 5e-6, a cost of 3.9e-11): 'bnb' pruned with the
    floor max(1, |UB|) on its tolerance, every node was within 1e-9 of the first leaf, and that
    leaf came back 'optimal' 2.3e-4 above the optimum; the cut is relative now (bnb.rules.cut)."""
    problem = _rotations()
    x0, u_prev = np.array([5.23780263536765e-06, 3.0240467614916415e-06]), -5.034246877826319e-05
    ref = problem.solve(x0, u_prev, method="enumerate", solver="daqp")
    sol = problem.solve(x0, u_prev, method="bnb")
    assert sol.modes.tolist() == ref.modes.tolist() == [1, 1, 2, 2]
    assert sol.cost == pytest.approx(ref.cost, rel=1e-9)
