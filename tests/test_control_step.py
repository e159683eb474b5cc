"""The compiled control step (:mod:`hybridmpc.methods.bnb.compiled_step`) behind :class:`BnBController`.

It must give the full path's answers (``problem.solve(..., method='bnb')``), re-simulate through
the true system exactly as :meth:`HorizonProblem.evaluate_theta` does, and hand every case
outside its path (another working unit, references, soft bounds, options) to the full path.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from test_general import random_system

import hybridmpc as hm
from hybridmpc import examples
from hybridmpc.bench.suites import sample_instances
from hybridmpc.control import BnBController, RecedingHorizonController
from hybridmpc.methods.bnb.compiled_step import CompiledStep, check_plan, plan_data


def _loop(problem, ctrl, x0, u_prev, steps):
    out, x, u = [], np.array(x0, dtype=float), u_prev
    ctrl.reset()
    for _ in range(steps):
        st = ctrl(x, u)
        out.append(st)
        x, u = problem.system.step(x, st.u), st.u
    return out


@pytest.mark.parametrize("problem, states", [
    (examples.seron2005(4), [(i.x0, i.u_prev) for i in sample_instances(3)]),
    (examples.dead_zone(4), [([0.8, -0.5], 0.0), ([-0.6, 0.9], 0.3)]),
    (examples.humanoid_walls(3), [([0.3, 0.5], None), ([-0.2, -1.0], None)]),
    # a regularised lifted Hessian: the winning leaf re-solved as its condensed QP
    (examples.bemporad_morari1999(4), [(i.x0, i.u_prev) for i in sample_instances(2, problem="bemporad_morari1999")]),
])
def test_compiled_steps_give_the_full_paths_answers(problem, states):
    fast, full = BnBController(problem), BnBController(problem, compiled=False)
    assert fast.step is not None and full.step is None
    for x0, u_prev in states:
        a, b = _loop(problem, fast, x0, u_prev, 12), _loop(problem, full, x0, u_prev, 12)
        for sa, sb in zip(a, b):
            assert sa.info["path"] == "compiled" and sb.info["path"] == "full"
            assert sa.modes == sb.modes
            np.testing.assert_allclose(sa.solution.inputs, sb.solution.inputs, rtol=1e-9, atol=1e-12)
            assert sa.solution.cost == pytest.approx(sb.solution.cost, rel=1e-12, abs=1e-14)
            assert sa.solution.status == "optimal" and sa.solve_time >= sa.info["method_time"] > 0
            assert sa.solution.solver == sb.solution.solver
            ea, eb = sa.solution.extra, sb.solution.extra
            assert (ea["leaves"], ea["regularization"]) == (eb["leaves"], eb["regularization"])
            if eb["regularization"]:  # the re-solved leaf's value, as the full path's
                assert ea["qp_value"] == pytest.approx(eb["qp_value"], rel=1e-12)


def _evaluate_both(problem, theta, U):
    ev = problem.evaluate_theta(theta, problem.input_array(U))
    states = np.empty((problem.horizon + 1, problem.nx))
    x0, u_prev = problem.split_theta(theta)
    ok, cost, viol = check_plan(np.array(x0), np.ascontiguousarray(U.reshape(problem.horizon, problem.nu)),
                                np.array(u_prev), plan_data(problem), states)
    return ev, ok, cost, viol, states


@pytest.mark.parametrize("problem", [
    examples.seron2005(5),
    examples.bemporad_morari1999(4),
    hm.HorizonProblem(random_system(np.random.default_rng(3), nu=2, n_modes=3), 4, np.eye(2), np.diag([0.1, 0.2]),
                      rate_limit=[0.5, 1.0], input_bounds=(-1.0, 1.0), state_bounds=(-2.0, 2.0), terminal=None),
])
def test_the_compiled_re_simulation_is_the_true_systems(problem):
    rng = np.random.default_rng(0)
    for _ in range(20):
        x0 = rng.uniform(-1.5, 1.5, problem.nx)
        theta = np.concatenate([rng.uniform(-1, 1, problem.nu), x0])
        U = rng.uniform(-1.5, 1.5, (problem.horizon, problem.nu))  # some violate the limits
        ev, ok, cost, viol, states = _evaluate_both(problem, theta, U)
        assert ok
        np.testing.assert_allclose(states, ev.states, rtol=1e-12, atol=1e-12)
        assert cost == pytest.approx(ev.cost, rel=1e-12)
        assert max(viol, 0.0) == pytest.approx(ev.violation, rel=1e-12, abs=1e-14)


def test_outside_its_path_the_full_path_answers():
    paper = examples.seron2005(4)
    ctrl = BnBController(paper)
    big = ctrl(np.array([0.0, 300.0, -200.0]), 0.0)   # working unit 256: the full path
    assert big.info["path"] == "full"
    assert big.solution.cost == pytest.approx(paper.solve([0.0, 300.0, -200.0], 0.0, method="bnb").cost, rel=1e-9)
    ctrl.reset()
    tracked = ctrl(np.zeros(3), 0.0, x_ref=[0.02, 1.0, 1.0])  # references: the full path
    assert tracked.info["path"] == "full"
    assert BnBController(paper, max_nodes=50).step is None    # options: the full path
    assert CompiledStep(examples.bemporad_morari1999(3)).unavailable == ""  # (the leaf is re-solved)
    soft = paper.replace(state_bounds=(-5.0, 5.0), soft_weight=1.0)
    assert "soft state bounds" in CompiledStep(soft).unavailable and BnBController(soft).step is None
    with pytest.raises(hm.ModelError, match="x0: expected"):
        ctrl(np.zeros(2), 0.0)  # a bad state is the full path's error
    with pytest.raises(hm.InfeasibleError):
        ctrl(np.array([0.0, 1.0, 1.0]), 50.0)  # u_(N-1) cannot reach [l, r] from u_prev = 50 under (10)


def test_controllers_report_the_wall_time_of_the_call():
    paper = examples.seron2005(3)
    st = RecedingHorizonController(paper, "enumerate")(np.array([0.0, 1.0, 1.0]), 0.0)
    assert st.solve_time >= st.info["method_time"] > 0


def test_the_persistent_solver_answers_as_problem_solve():
    from hybridmpc.methods.bnb import BnBSolver

    paper = examples.seron2005(6)
    solver = BnBSolver(paper)
    assert solver.compiled_unavailable == ""
    for inst in sample_instances(6, seed=3):
        ref = paper.solve(inst.x0, inst.u_prev, method="bnb")
        sol = solver(inst.x0, inst.u_prev)
        assert solver.last_path == "compiled"
        assert sol.cost == pytest.approx(ref.cost, rel=1e-12) and np.array_equal(sol.modes, ref.modes)
        # the same search on both paths: the same nodes and Goldfarb-Idnani steps
        assert (sol.extra["nodes"], sol.extra["qp_iterations"]) == (ref.extra["nodes"], ref.extra["qp_iterations"])
        assert sol.extra["qp_iterations"] >= 1
        warm = solver(inst.x0, inst.u_prev, previous=ref.modes)  # any plan: it changes the work only
        assert warm.cost == pytest.approx(ref.cost, rel=1e-12)
    with pytest.raises(hm.ModelError, match=r"previous: expected the previous plan's 6 mode numbers in 1\.\.3"):
        solver(inst.x0, inst.u_prev, previous=[1, 7, 1, 1, 1, 1])  # the full path reports a bad plan
    assert solver.last_path == "full"
    with pytest.raises(hm.ModelError, match="max_nodes: expected a positive integer"):
        BnBSolver(paper, max_nodes=0)(inst.x0, inst.u_prev)  # option values: checked by the full path
    with pytest.raises(hm.ModelError, match="max_node: unknown option of method 'bnb'; did you mean 'max_nodes'"):
        BnBSolver(paper, max_node=10)
    assert "act on the full path" in BnBSolver(paper, max_nodes=10).compiled_unavailable
    assert BnBSolver(paper, time_limit=1.0).compiled_unavailable == ""


def test_a_time_limit_stays_on_the_compiled_path():
    from hybridmpc.methods.bnb import BnBSolver

    problem = examples.seron2005(12)
    inst = sample_instances(2)[1]
    ref = problem.solve(inst.x0, inst.u_prev, method="bnb")
    roomy = BnBSolver(problem, time_limit=30.0)
    sol = roomy(inst.x0, inst.u_prev)
    assert roomy.last_path == "compiled" and sol.status == "optimal" and sol.cost == pytest.approx(ref.cost, rel=1e-12)
    tight = BnBSolver(problem, time_limit=1e-7)
    with pytest.raises(hm.SolverError, match=r"no feasible mode sequence found within time_limit = 1e-07 s"):
        tight(inst.x0, inst.u_prev)  # stopped at the first node, no incumbent yet
    stopped = tight(inst.x0, inst.u_prev, previous=ref.modes)  # the shifted plan is an incumbent
    assert tight.last_path == "compiled" and stopped.status in ("user_limit", "optimal")
    assert stopped.cost >= ref.cost * (1 - 1e-12)
    ev = problem.evaluate(inst.x0, inst.u_prev, stopped.inputs)
    assert ev.violation <= 1e-6 and ev.cost == pytest.approx(stopped.cost, rel=1e-12)


def _assert_unpacks(packed, layout, data):
    """Each entry of ``layout`` cut from ``packed = (F, I, L)`` is the array ``data[name]``."""
    F, I, L = packed
    assert L.shape == (len(layout), 5) and F.dtype == float and I.dtype == np.int64
    for k, (name, ndim, _) in enumerate(layout):
        kind, offset, *shape = L[k].tolist()
        value = np.asarray(data[name])
        buf = F if kind == 0 else I
        view = buf[offset:offset + value.size].reshape(value.shape)
        assert kind == (0 if value.dtype.kind == "f" else 2 if value.dtype.kind == "b" else 1), name
        assert tuple(shape[:ndim]) == value.shape and np.array_equal(view, value), name


def test_the_packed_constants_are_the_step_data_and_the_tables():
    from hybridmpc.methods.bnb import method, readers
    from hybridmpc.methods.bnb.compiled_step import FIRST_PLAN, STEP_LAYOUT
    from hybridmpc.methods.bnb.packing import flat, pack
    from hybridmpc.methods.bnb.tables import TABLE_LAYOUT

    problem = examples.humanoid_walls(3)  # 3 inputs: every dimension of the layout is used
    step = CompiledStep(problem)
    tree = method.problem_cache(problem.working_at(problem.unit))
    plan = dict(zip([entry[0] for entry in STEP_LAYOUT[FIRST_PLAN:]], plan_data(problem)))
    own = dict(last=np.array(method.shift_modes(problem)), auto=problem.auto_unit, unit=float(problem.unit),
               data_scale=float(problem.data_scale), rate_matters=problem.has_rate_limit, check_value=True,
               resolve=bool(tree.tables.regularization), N=3, nm=problem.system.n_modes,
               allowed=tree.search_tables.allowed)
    _assert_unpacks(step._packed, STEP_LAYOUT, {**own, **plan})
    tables = dict(zip([entry[0] for entry in TABLE_LAYOUT], flat(tuple(tree.search_tables))))
    _assert_unpacks(tree.packed_tables, TABLE_LAYOUT, tables)
    # the compiled reader gives back the named tables, field by field
    unpacked = readers.unpack_tables(*tree.packed_tables)
    for name, got, want in zip(tree.search_tables._fields, unpacked, tree.search_tables):
        if isinstance(want, tuple):
            assert all(np.array_equal(a, b) for a, b in zip(got, want)), name
        else:
            assert np.array_equal(got, want) and np.asarray(got).dtype == np.asarray(want).dtype, name
    with pytest.raises(ValueError, match="pack: N has 1 dimensions, the layout says 0"):
        pack(dict(tables, N=np.zeros(2)), TABLE_LAYOUT)  # N is a scalar
    with pytest.raises(ValueError, match="pack: blocks has dtype float64, the layout says kind 'i'"):
        pack(dict(tables, blocks=tables["blocks"].astype(float)), TABLE_LAYOUT)


def test_a_trusted_solution_is_the_dataclasss():
    sol = examples.seron2005(3).solve([0.0, 1.0, 1.0], 0.0, method="bnb")
    values = {f.name: getattr(sol, f.name) for f in dataclasses.fields(hm.Solution)}
    fast = hm.Solution.trusted(**values)
    assert type(fast) is hm.Solution and all(getattr(fast, k) is v for k, v in values.items())
    assert fast.first_input == sol.first_input
    with pytest.raises(dataclasses.FrozenInstanceError):
        fast.cost = 0.0
    del values["slack"]
    with pytest.raises(TypeError, match="Solution.trusted: expected the fields"):
        hm.Solution.trusted(**values)


def test_any_previous_plan_gives_the_optimum_and_a_bad_one_takes_the_full_path():
    problem = examples.seron2005(5)
    step = CompiledStep(problem)
    x0, u_prev = [0.2, 1.2, 1.6], 0.3
    first = step(x0, u_prev)
    assert first.modes.dtype == np.int64 and first.inputs.shape == (5,)
    x1, u1 = first.states[1], first.first_input
    ref = problem.solve(x1, u1, method="bnb")
    for plan in (first.modes, [1, 1, 1, 1, 1], np.array([3, 3, 1, 2, 2], dtype=np.int32)):
        sol = step(x1, u1, plan)  # the returned plan (a receding-horizon loop), a list, int32
        assert sol.cost == pytest.approx(ref.cost, rel=1e-12) and np.array_equal(sol.modes, ref.modes)
    for bad in ([1, 1, 4, 1, 1], [1, 1, 1, 1], [1.0, 1.5, 1, 1, 1], [0, 1, 1, 1, 1]):
        assert step(x1, u1, bad) is None, bad  # the full path reports it (BnBSolver)


def test_a_step_still_compiling_in_the_child_process_leaves_its_calls_to_the_full_path(monkeypatch):
    """While the child process of the first compilation still compiles the step
    (:func:`hybridmpc._compile.aside_pending`), a controller's steps take the full path -- the
    same answers, without waiting for it; the first call after the child is done loads the
    compiled step and uses it."""
    from hybridmpc.methods.bnb import compiled_step

    pending = [True]
    monkeypatch.setattr(compiled_step, "aside_pending", lambda part: pending[0])
    problem = examples.seron2005(5)
    ctrl = BnBController(problem)
    x0, u_prev = np.asarray(examples.SERON2005_X0, dtype=float), examples.SERON2005_U_PREV
    early = ctrl(x0, u_prev)
    assert early.info["path"] == "full" and not ctrl.step._step_ready
    pending[0] = False
    ctrl.reset()
    later = ctrl(x0, u_prev)
    assert later.info["path"] == "compiled" and ctrl.step._step_ready
    assert later.solution.cost == pytest.approx(early.solution.cost, rel=1e-12)
    np.testing.assert_allclose(later.solution.inputs, early.solution.inputs, rtol=0, atol=1e-9)
