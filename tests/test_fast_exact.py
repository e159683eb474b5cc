"""Fast exact methods ('bnb', ...) against enumeration: same optimum, feasible inputs, same errors.

Enumeration (one Clarabel QP per mode sequence) is the reference wherever it runs. Random states
are drawn with a fixed seed; states that enumeration finds infeasible must be infeasible for the
fast methods too.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest

import hybridmpc
from hybridmpc import InfeasibleError, ModelError, examples
from hybridmpc.control import BnBController, RecedingHorizonController
from hybridmpc.methods.bnb import prepare
from hybridmpc.methods.bnb.progress import live_array
from hybridmpc.simulate import simulate

#: The methods this file covers (every fast exact method registered by the library).
FAST = [m for m in hybridmpc.EXACT_METHODS if m not in ("enumerate", "miqp")]
#: ... with their options ('bnb' has one engine, the compiled search; its condensed leaves are checked too).
CASES = [pytest.param(m, {}, id=m) for m in FAST] + [pytest.param("bnb", {"leaves": "condensed"},
                                                                  id="bnb-condensed")]
RTOL = 1e-6


@functools.cache
def _reference(kind, N, n, seed, **kwargs):
    """A problem of ``examples.<kind>`` and its :func:`_states` (shared by every method)."""
    problem = getattr(examples, kind)(N, **kwargs)
    return problem, _states(problem, n, seed)


def _states(problem, n, seed):
    """``n`` random (x0, u_prev) pairs with the enumeration reference, plus infeasible ones seen."""
    rng = np.random.default_rng(seed)
    nx = problem.system.nx
    backlash = isinstance(problem.system, hybridmpc.BacklashSystem)
    feasible, infeasible = [], []
    while len(feasible) < n:
        x0 = rng.uniform(-2.0, 2.0, nx)
        if backlash:
            x0[0] = rng.uniform(-1.0, 1.0)
        u_prev = float(rng.uniform(-1.5, 1.5))
        try:
            ref = problem.solve(x0, u_prev, method="enumerate")
        except InfeasibleError:
            infeasible.append((x0, u_prev))
            continue
        feasible.append((x0, u_prev, ref))
    return feasible, infeasible


def _check(problem, method, n, seed, states=None, **options):
    feasible, infeasible = states if states is not None else _states(problem, n, seed)
    for x0, u_prev, ref in feasible:
        sol = problem.solve(x0, u_prev, method=method, **options)
        assert sol.status == "optimal"
        assert sol.method == method
        assert abs(sol.cost - ref.cost) <= RTOL * max(1.0, abs(ref.cost)), (x0, u_prev, sol.modes, ref.modes)
        assert sol.violation <= problem.feasibility_tol(x0, u_prev)
        assert len(sol.inputs) == problem.horizon
        for j, mode in enumerate(sol.modes):
            assert mode - 1 in problem.allowed_modes(j)
        assert sol.n_qp >= 1 and sol.extra["nodes"] >= 1
        if method == "bnb":
            assert sol.extra["engine"] == "compiled"
    for x0, u_prev in infeasible[:5]:
        with pytest.raises(InfeasibleError):
            problem.solve(x0, u_prev, method=method, **options)


def test_registered():
    assert "bnb" in hybridmpc.METHODS
    assert "bnb" in hybridmpc.EXACT_METHODS
    assert FAST


@pytest.mark.parametrize("method, opts", CASES)
@pytest.mark.parametrize("N, n", [(2, 30), (3, 30), (4, 30), (5, 30), (6, 8)])
def test_seron2005_exact(method, opts, N, n):
    problem, states = _reference("seron2005", N, n, 100 + N)
    _check(problem, method, n, 100 + N, states, **opts)


@pytest.mark.parametrize("method, opts", CASES)
@pytest.mark.parametrize("N", [2, 3, 4, 5, 6])
def test_seron2005_restricted(method, opts, N):
    problem, states = _reference("seron2005", N, 15, 200 + N, restricted=True)
    _check(problem, method, 15, 200 + N, states, **opts)


@pytest.mark.parametrize("method, opts", CASES)
@pytest.mark.parametrize("N", [2, 3, 4, 5, 6])
def test_two_mode_pwa(method, opts, N):
    problem, states = _reference("two_mode_pwa", N, 12, 300 + N)
    _check(problem, method, 12, 300 + N, states, **opts)


@pytest.mark.parametrize("method, opts", CASES)
@pytest.mark.parametrize("N", [2, 3, 4, 5])
def test_saturated_input(method, opts, N):
    problem, states = _reference("saturated_input", N, 10, 400 + N)
    _check(problem, method, 10, 400 + N, states, **opts)


def test_seron2005_with_bounds_and_slow_rate():
    # magnitude bounds and a rate limit below the dead-zone width exercise other rows
    problem = examples.seron2005(4, rate_limit=0.5, input_bounds=(-1.2, 1.0))
    _check(problem, "bnb", 15, seed=7)


def test_random_pwa_systems():
    """Two-mode systems split by a random hyperplane, random (stable-ish) dynamics, N = 3."""
    rng = np.random.default_rng(11)
    for _ in range(6):
        A1, A2 = (0.6 * rng.standard_normal((2, 2)) for _ in range(2))
        B1, B2 = rng.standard_normal(2), rng.standard_normal(2)
        c = 0.3 * rng.standard_normal(2)
        h = rng.standard_normal(2)
        modes = [hybridmpc.PWAMode(A1, B1, c, [h], [0.5], [0.0]),
                 hybridmpc.PWAMode(A2, B2, -c, [-h], [-0.5], [0.0])]
        problem = hybridmpc.HorizonProblem(hybridmpc.PWASystem(modes), 3, np.eye(2), 0.1, 1.0, (-2.0, 2.0))
        _check(problem, "bnb", 6, seed=int(rng.integers(1 << 30)))


@pytest.mark.parametrize("leaves", ["lifted", "condensed"])
def test_leaf_kinds_agree(leaves):
    _check(*_reference("seron2005", 4, 10, 500)[:1], "bnb", 10, 500, _reference("seron2005", 4, 10, 500)[1],
           leaves=leaves)
    _check(*_reference("two_mode_pwa", 4, 6, 501)[:1], "bnb", 6, 501, _reference("two_mode_pwa", 4, 6, 501)[1],
           leaves=leaves)


@pytest.mark.parametrize("method, opts", CASES)
def test_horizon_one(method, opts):
    # N = 1: the dead-zone leaf has two equalities on one variable (z_1 = z_0 and z_1 = 0)
    _check(examples.seron2005(1), method, 10, 600, **opts)
    _check(examples.seron2005(1, rate_limit=0.2), method, 5, 601, **opts)


def test_prepare_changes_timing_not_results():
    problem = examples.seron2005(4)
    prepare(problem)  # the tables and the compiled search
    _check(problem, "bnb", 10, 602)
    with pytest.raises(ModelError, match="leaves"):
        prepare(problem, leaves="dense")


def test_regularization_only_where_singular():
    # the backlash lifted Hessian is definite: nothing added, lifted leaves
    sol = examples.seron2005(4).solve([0.1, 1.0, -0.5], 0.2, method="bnb")
    assert sol.extra["regularization"] == 0.0 and sol.extra["leaves"] == "lifted"
    # x_N of the two-mode system has no cost: its null space is regularized, leaves stay condensed
    problem = examples.two_mode_pwa(4)
    sol = problem.solve([1.0, -0.5], 0.0, method="bnb")
    assert 0.0 < sol.extra["regularization"] < 1e-8 and sol.extra["leaves"] == "condensed"
    # the effect on the cost is far below the tolerance: lifted (regularized) leaves agree
    lifted = problem.solve([1.0, -0.5], 0.0, method="bnb", leaves="lifted")
    assert abs(lifted.cost - sol.cost) <= 1e-9 * max(1.0, sol.cost)


@pytest.mark.parametrize("method, opts", CASES)
def test_infeasible_state(method, opts):
    problem = examples.seron2005(5)
    with pytest.raises(InfeasibleError, match="rate limit"):
        problem.solve([10.0, 0.0, 0.0], 10.3, method=method, **opts)


def test_incumbent_changes_work_not_result():
    problem = examples.seron2005(5)
    x0, u_prev = [0.2, 1.5, -0.7], 0.4
    cold = problem.solve(x0, u_prev, method="bnb")
    for incumbent in (cold.modes, [1, 1, 1, 1, 1], [[3, 3, 3, 3, 3], tuple(cold.modes)]):
        warm = problem.solve(x0, u_prev, method="bnb", incumbent=incumbent)
        assert warm.cost == pytest.approx(cold.cost, rel=1e-9, abs=1e-12)
        np.testing.assert_allclose(warm.inputs, cold.inputs, atol=1e-7)
    warm = problem.solve(x0, u_prev, method="bnb", incumbent=cold.modes)
    assert warm.extra["incumbent_value"] == pytest.approx(cold.extra["qp_value"], rel=1e-9)


def test_warm_and_cold_closed_loops_agree():
    problem = examples.seron2005(5)
    rng = np.random.default_rng(5)
    dist = rng.normal(0.0, 0.2, (25, 2))
    frames = {}
    for name, ctrl in [("warm", BnBController(problem)),
                       ("cold", BnBController(problem, warm_start=False)),
                       ("rhc", RecedingHorizonController(problem, "bnb"))]:
        frames[name] = simulate(problem.system, ctrl, [0.0, 2.0, -1.0], 0.0, steps=25, disturbance=dist)
    np.testing.assert_allclose(frames["warm"].u, frames["cold"].u, atol=1e-8)
    np.testing.assert_allclose(frames["warm"].u, frames["rhc"].u, atol=1e-8)
    assert (frames["warm"].modes == frames["cold"].modes).all()
    assert {"nodes", "n_qp"} <= set(frames["warm"].columns)
    # the controller matches the enumeration controller too
    ref = simulate(problem.system, RecedingHorizonController(problem, "enumerate"), [0.0, 2.0, -1.0], 0.0,
                   steps=6, disturbance=dist[:6])
    np.testing.assert_allclose(frames["warm"].u[:6], ref.u, atol=1e-6)


def test_controller_protocol_and_reset():
    problem = examples.seron2005(4)
    ctrl = BnBController(problem)
    assert ctrl.name == "bnb" and ctrl.R == problem.R and ctrl.Q is problem.Q
    assert ctrl.candidates() is None
    step = ctrl([0.0, 1.0, 1.0], 0.0)
    assert step.solution is not None and len(step.modes) == 4
    cands = ctrl.candidates()
    assert cands and all(len(c) == 4 for c in cands)
    ctrl.reset()
    assert ctrl.candidates() is None
    with pytest.raises(ModelError, match="incumbent"):
        BnBController(problem, incumbent=[1, 1, 1, 1])
    with pytest.raises(ModelError, match="bogus"):
        BnBController(problem, bogus=1)


def test_max_nodes():
    problem = examples.seron2005(6)
    x0, u_prev = [0.3, -1.2, 0.8], -0.2
    exact = problem.solve(x0, u_prev, method="bnb")
    limited = problem.solve(x0, u_prev, method="bnb", max_nodes=1)
    assert limited.status in ("user_limit", "optimal")
    assert limited.cost >= exact.cost - 1e-9 * max(1.0, exact.cost)
    # the search reads the clock at every node (more: test_compiled_limits_and_incumbents)
    timed = problem.solve(x0, u_prev, method="bnb", time_limit=1e-9, incumbent=exact.modes)
    assert timed.status == "user_limit" and timed.cost == pytest.approx(exact.cost, rel=1e-9)
    with pytest.raises(hybridmpc.SolverError, match="time_limit"):
        problem.solve(x0, u_prev, method="bnb", time_limit=1e-9)


@pytest.mark.parametrize("options, match", [
    (dict(bogus=1), "bogus"),
    (dict(solver="clarabel"), "solver"),
    (dict(max_nodes=0), "max_nodes"),
    (dict(leaves="dense"), "leaves"),
    (dict(time_limit=0), "time_limit"),
    (dict(time_limit="1"), "time_limit"),
    (dict(incumbent=[1, 2, 3]), "incumbent"),
    (dict(incumbent=[1, 2, 3, 4, 5]), "incumbent"),
    (dict(incumbent=[1.5, 1, 1, 1]), "incumbent"),
    (dict(incumbent="1111"), "incumbent"),
])
def test_bad_options(options, match):
    problem = examples.seron2005(4, restricted=True)
    with pytest.raises(ModelError, match=match):
        problem.solve([0.0, 1.0, 1.0], 0.0, method="bnb", **options)


def test_restricted_incumbent_must_be_allowed():
    problem = examples.seron2005(4, restricted=True)  # no dead zone (mode 2) anywhere
    with pytest.raises(ModelError, match="not allowed"):
        problem.solve([0.0, 1.0, 1.0], 0.0, method="bnb", incumbent=[1, 2, 3, 1])


# ----------------------------------------------------------------------------------------------
# the compiled search of 'bnb'
# ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("kind, kwargs", [("seron2005", {}), ("seron2005", {"restricted": True}),
                                          ("two_mode_pwa", {}), ("saturated_input", {})])
def test_search_finds_the_enumerated_optimum(kind, kwargs):
    """The compiled search's optimum is enumeration's (DAQP, one QP per sequence) at N = 2..7,
    also under limits that do not stop it (they switch guessed leaves on)."""
    for N in range(2, 8):
        problem = getattr(examples, kind)(N, **kwargs)
        rng = np.random.default_rng(700 + N)
        for _ in range(8):
            x0 = rng.uniform(-2.0, 2.0, problem.system.nx)
            u_prev = float(rng.uniform(-1.5, 1.5))
            try:
                py = problem.solve(x0, u_prev, method="enumerate", solver="daqp")
            except InfeasibleError:
                with pytest.raises(InfeasibleError):
                    problem.solve(x0, u_prev, method="bnb", engine="compiled")
                continue
            co = problem.solve(x0, u_prev, method="bnb", engine="compiled")
            assert co.extra["engine"] == "compiled"
            assert co.extra["qp_iterations"] >= 0
            assert co.cost == pytest.approx(py.cost, rel=1e-9, abs=1e-12), (N, x0, u_prev)
            # limits that do not stop the search switch guessed leaves on: same answer, no fallback
            for limits in ({"time_limit": 60.0}, {"max_nodes": 10 ** 6}):
                lim = problem.solve(x0, u_prev, method="bnb", engine="compiled", **limits)
                assert lim.extra["engine"] == "compiled" and lim.status == "optimal", limits
                assert lim.cost == pytest.approx(py.cost, rel=1e-9, abs=1e-12), (N, x0, u_prev, limits)
            if (co.modes != py.modes).any():  # a tie: the other method's sequence costs the same
                assert problem.evaluate(x0, u_prev, co.inputs).cost == pytest.approx(py.cost, rel=1e-9, abs=1e-12)


def test_deferred_node_qps_keep_the_nodes_and_the_answer():
    """Node QPs stopped at the next key and pushed back (``extra['deferred']``): on
    ``humanoid_walls`` at N = 10 (infeasible children in its dives) the compiled search defers,
    pops the same nodes as the search without slots (nothing deferred there) and finds the same
    optimum as it and as enumeration (DAQP, every QP to the end)."""
    from hybridmpc.bench.problems import make_problem, sample_instances
    from hybridmpc.methods.bnb import kernel
    from hybridmpc.methods.bnb.method import problem_cache
    from hybridmpc.methods.bnb.rules import limits

    problem = make_problem("exact", 10, "humanoid_walls")
    unit = problem.unit
    tree = problem_cache(problem.working_at(unit))
    deferred = 0
    for inst in sample_instances(5, problem="humanoid_walls")[1:]:
        co = problem.solve(inst.x0, inst.u_prev, method="bnb", engine="compiled")
        py = problem.solve(inst.x0, inst.u_prev, method="enumerate", solver="daqp")
        assert co.extra["engine"] == "compiled" and co.cost == pytest.approx(py.cost, rel=1e-9)
        assert co.extra["deferred"] >= 0
        deferred += co.extra["deferred"]
        theta = problem.theta(inst.x0, inst.u_prev) / unit
        runs = [kernel.search(theta, tree.no_seeds, limits(None, None, kernel.CLOCK_ID, slot_bytes),
                              *tree.packed_tables, kernel.callee_addresses(), live_array())
                for slot_bytes in (kernel.SLOT_BYTES, 0)]
        (code_a, seq_a, _, value_a, stats_a), (code_b, seq_b, _, value_b, stats_b) = runs
        assert code_a == code_b == 0 and np.array_equal(seq_a, seq_b) and value_a == pytest.approx(value_b, rel=1e-10)
        assert stats_b[6] == 0 and stats_a[0] == stats_b[0] == co.extra["nodes"]  # the same nodes popped
    assert deferred > 0


def _patched_search(monkeypatch, make):
    from hybridmpc.methods.bnb import kernel

    real = kernel.search
    monkeypatch.setattr(kernel, "search", lambda *args: make(real(*args)))


#: An option that takes 'bnb''s full path (solve_bnb) rather than the front door's compiled step.
FULL = {"leaves": "lifted"}


def _failing_once(fail):
    """A wrapper of the search's answer that applies ``fail`` to the first call only."""
    calls = []

    def make(out):
        calls.append(out)
        return fail(out) if len(calls) == 1 else out

    return make, calls


def test_kernel_failure_is_retried_cold(monkeypatch):
    from hybridmpc.status import SOLVER_ERROR

    problem = examples.seron2005(5)
    x0, u_prev = [0.2, 1.5, -0.7], 0.4
    ref = problem.solve(x0, u_prev, method="enumerate", solver="daqp")
    make, calls = _failing_once(lambda out: (SOLVER_ERROR,) + out[1:])
    _patched_search(monkeypatch, make)
    sol = problem.solve(x0, u_prev, method="bnb", **FULL)
    assert len(calls) == 2 and sol.extra["engine"] == "compiled"
    assert sol.cost == pytest.approx(ref.cost, rel=1e-9)
    # failing twice is an error, not a wrong answer
    _patched_search(monkeypatch, lambda out: (SOLVER_ERROR,) + out[1:])
    with pytest.raises(hybridmpc.SolverError, match="failed numerically"):
        problem.solve(x0, u_prev, method="bnb", **FULL)


def test_kernel_answer_is_checked_by_resimulation(monkeypatch):
    # a kernel value that the re-simulated inputs do not reproduce is not trusted
    problem = examples.seron2005(5)
    x0, u_prev = [0.2, 1.5, -0.7], 0.4
    ref = problem.solve(x0, u_prev, method="enumerate", solver="daqp")
    make, calls = _failing_once(lambda out: out[:3] + (out[3] * 0.99, out[4]))
    _patched_search(monkeypatch, make)
    sol = problem.solve(x0, u_prev, method="bnb", **FULL)
    assert len(calls) == 2 and sol.cost == pytest.approx(ref.cost, rel=1e-9)


def test_python_engine_removed():
    problem = examples.seron2005(4)
    with pytest.raises(ModelError, match="'python' was removed"):
        problem.solve([0.0, 1.0, 1.0], 0.0, method="bnb", engine="python")
    assert problem.solve([0.0, 1.0, 1.0], 0.0, method="bnb", engine="auto").extra["engine"] == "compiled"


def test_compiled_limits_and_incumbents():
    problem = examples.seron2005(6)
    x0, u_prev = [0.3, -1.2, 0.8], -0.2
    exact = problem.solve(x0, u_prev, method="bnb", engine="compiled")
    limited = problem.solve(x0, u_prev, method="bnb", engine="compiled", max_nodes=1)
    assert limited.extra["nodes"] == 1 and limited.status == "user_limit"
    assert limited.cost >= exact.cost - 1e-9 * max(1.0, exact.cost)
    with pytest.raises(ModelError, match="engine"):
        problem.solve(x0, u_prev, method="bnb", engine="numba")
    timed = problem.solve(x0, u_prev, method="bnb", engine="compiled", time_limit=1e-9, incumbent=exact.modes)
    assert timed.status == "user_limit" and timed.extra["nodes"] == 0
    assert timed.cost == pytest.approx(exact.cost, rel=1e-9)
    assert timed.extra["incumbent_value"] == pytest.approx(exact.extra["qp_value"], rel=1e-9)
    with pytest.raises(hybridmpc.SolverError, match="no feasible mode sequence found within time_limit"):
        problem.solve(x0, u_prev, method="bnb", engine="compiled", time_limit=1e-9)
    # a generous limit changes nothing
    roomy = problem.solve(x0, u_prev, method="bnb", engine="compiled", time_limit=60.0)
    assert roomy.status == "optimal" and roomy.cost == pytest.approx(exact.cost, rel=1e-12)
    # a search stopped part way (restricted problem, weak bound) answers with a guessed leaf or
    # says it found none
    problem = examples.seron2005(10, restricted=True)
    x0, u_prev = [0.0, 2.0, -1.0], 0.0
    exact = problem.solve(x0, u_prev, method="bnb", engine="compiled")
    limit = 0.3 * exact.solve_time
    try:
        guessed = problem.solve(x0, u_prev, method="bnb", engine="compiled", time_limit=limit)
    except hybridmpc.SolverError as exc:
        assert "no feasible mode sequence found within time_limit" in str(exc)
    else:
        assert guessed.status in ("user_limit", "optimal") and guessed.cost >= exact.cost - 1e-9 * exact.cost


def test_node_bound_is_the_tree_size_and_bounds_every_search():
    """``extra['node_bound']``: the number of allowed prefixes (each popped at most once), the same
    from the compiled step; no search pops more nodes, whatever the engine or the incumbent."""
    from hybridmpc.bench.suites import sample_instances

    assert examples.seron2005(3).solve([0.0, 1.0, 1.0], 0.0, method="bnb").extra["node_bound"] == 1 + 3 + 9 + 27
    restricted = examples.seron2005(4, restricted=True)
    assert restricted.solve([0.0, 1.0, 1.0], 0.0, method="bnb").extra["node_bound"] == 1 + 2 + 4 + 8 + 16
    problem = examples.seron2005(5)
    for inst in sample_instances(6):
        sol = problem.solve(inst.x0, inst.u_prev, method="bnb")
        assert sol.extra["node_bound"] == 364 and sol.extra["nodes"] <= 364
        assert sol.n_qp <= 2 * sol.extra["node_bound"]
    ctrl = BnBController(problem)
    x, u = np.array([0.0, 2.0, -1.5]), 0.0
    for _ in range(10):
        st = ctrl(x, u)
        assert st.info["path"] == "compiled" and st.solution.extra["node_bound"] == 364
        assert st.info["nodes"] <= st.solution.extra["node_bound"]
        x, u = problem.system.step(x, st.u), st.u


def test_edge_terms_vanish_on_the_edges_and_raise_the_band(monkeypatch):
    """Without the dead zone a backlash stage's transitions lie on the edges of its band
    (``s_j = u_j - v_j / m`` is ``l`` or ``r``): the lifted cost gains ``mu_j (s_j - l)(r - s_j)``,
    the cost itself on the edges, more inside, with a Hessian >= (1 - EDGE_SHARE) of the plain one;
    the search then pops fewer nodes for the same optimum."""
    from hybridmpc.methods.bnb import tables

    N = 6
    plain, restricted = examples.seron2005(N), examples.seron2005(N, restricted=True)
    last_only = examples.seron2005(N).restricted(no_deadzone=False)
    L0, L = tables.Lifted(plain), tables.Lifted(restricted)
    assert L0.edge_mu.size == 0 and tables.Lifted(last_only).edge_mu.size == 1
    assert L.edge_mu.shape == (N,) and np.all(L.edge_mu > 0)
    bl = restricted.system.backlash
    rng = np.random.default_rng(7)

    def cost(lifted, w, t):
        return 0.5 * w @ lifted.H @ w + w @ lifted.Kf @ t + t @ lifted.Yhat @ t

    for _ in range(20):
        t = np.concatenate([rng.normal(size=L.nt), [1.0]])
        u = rng.normal(size=N)
        s_edge = np.where(rng.random(N) < 0.5, bl.left, bl.right)
        s_in = rng.uniform(bl.left, bl.right, N)
        for s in (s_edge, s_in):
            w = np.concatenate([u, bl.slope * (u - s)])
            gain = cost(L, w, t) - cost(L0, w, t)
            assert gain == pytest.approx(np.sum(L.edge_mu * (s - bl.left) * (bl.right - s)), abs=1e-9)
        assert abs(cost(L, np.concatenate([u, bl.slope * (u - s_edge)]), t)
                   - cost(L0, np.concatenate([u, bl.slope * (u - s_edge)]), t)) <= 1e-9
    assert np.linalg.eigvalsh(L.H - (1 - tables.EDGE_SHARE) * L0.H)[0] >= -1e-9 * np.abs(L0.H).max()

    from hybridmpc.bench.suites import sample_instances
    states = [(inst.x0, inst.u_prev) for inst in sample_instances(6)]
    with_edges = [examples.seron2005(10, restricted=True).solve(x0, u, method="bnb") for x0, u in states]
    monkeypatch.setattr(tables, "EDGE_SHARE", 0.0)
    without = [examples.seron2005(10, restricted=True).solve(x0, u, method="bnb") for x0, u in states]
    for a, b in zip(with_edges, without):
        assert a.cost == pytest.approx(b.cost, rel=1e-9)
    assert sum(a.extra["nodes"] for a in with_edges) < 0.7 * sum(b.extra["nodes"] for b in without)


@pytest.mark.parametrize("l, r, m, step", [(-0.3, 0.3, 1.0, 1.0), (-0.2, 0.5, 2.0, 0.5), (-0.4, 0.1, 0.5, 0.1)])
def test_play_hull_holds_on_true_transitions_and_cuts_the_band(l, r, m, step):
    """The facets of :func:`play_hull` hold on every true transition of the allowed modes from a
    ``z_j`` in the band of ``u_{j-1}`` within ``|du| <= step``, each is tight on some transition, and
    each cuts points that the band alone allows."""
    from hybridmpc.relaxation import play_hull

    bl = hybridmpc.Backlash(m, r, l)
    rng = np.random.default_rng(5)
    k = 20000
    up = rng.uniform(-2.0, 2.0, k)
    z = m * (up - rng.uniform(l, r, k))
    z[: k // 4] = m * (up[: k // 4] - rng.choice([l, r], k // 4))       # on the band's edges too
    du = rng.uniform(-step, step, k)
    du[k // 4: k // 2] = rng.choice([-step, 0.0, step], k // 4)
    u = up + du
    v = np.array([bl(a, b) for a, b in zip(z, u)])
    region = np.array([bl.region(a, b) for a, b in zip(z, u)])
    y = np.column_stack([du, u - z / m, (v - z) / m])
    for modes in [(0, 1, 2), (0, 2)]:
        F, f = play_hull(l, r, step, modes)
        assert F.shape == (len(f), 3) and len(f) >= 2
        assert np.all(np.abs(F[:, 0]) > 0) and np.all(np.abs(F[:, 2]) > 0)
        true = np.isin(region - 1, modes) & ((region != 2) | (np.abs(v - z) <= 1e-12))
        slack = f[:, None] - F @ y[true].T
        assert slack.min() >= -1e-9
        assert np.all(slack.min(axis=1) <= 1e-3 * max(1.0, step))        # every facet nearly touched
        # points of the band (m(u - r) <= v <= m(u - l)) with a z in the band of u_prev: some violate each facet
        vb = m * (u - rng.uniform(l, r, k))
        yb = np.column_stack([du, u - z / m, (vb - z) / m])
        assert np.all((F @ yb.T - f[:, None]).max(axis=1) > 1e-3 * step)


def test_play_hull_cuts_keep_the_optimum_and_save_nodes(monkeypatch):
    """With the play hull's cuts from the second stage on, 'bnb' finds the optima of the band alone
    (the enumeration's, checked elsewhere) with fewer nodes: on the paper's problem at N = 5 and on
    a backlash whose rate limit is below its dead-zone width."""
    from hybridmpc import relaxation
    from hybridmpc.bench.suites import sample_instances

    states = [(inst.x0, inst.u_prev) for inst in sample_instances(12)]
    kinds = [dict(), dict(rate_limit=0.4, input_bounds=(-1.5, 1.5))]
    cut = [[examples.seron2005(5, **kw).solve(x0, u, method="bnb") for x0, u in states] for kw in kinds]
    monkeypatch.setattr(relaxation, "play_hull", lambda *a: (np.zeros((0, 3)), np.zeros(0)))
    band = [[examples.seron2005(5, **kw).solve(x0, u, method="bnb") for x0, u in states] for kw in kinds]
    for with_cuts, without in zip(cut, band):
        for a, b in zip(with_cuts, without):
            assert a.cost == pytest.approx(b.cost, rel=1e-9)
        assert sum(a.extra["nodes"] for a in with_cuts) < 0.9 * sum(b.extra["nodes"] for b in without)
