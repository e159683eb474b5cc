"""The ball-and-paddle flip (issue #27; Marcucci & Tedrake, HSCC 2019, Section 7.2).

Its data against the source's numbers (TobiaMarcucci/pympc ``repeatability_evaluation/`` at
c69e679: ``numeric_parameters.py``, ``pwa_dynamics.py``, ``table_3_data.py``), its modes against
the source's equations of motion (the ceiling friction: the default against the slip, the
source's along it, ``ceiling_friction="source"``; only the source's regions overlap), its
registration in the catalogue and the harness, short-horizon cross-checks of the exact methods
from states where x_N = 0 is reachable in 2-3 steps and from a ceiling contact (every answer
re-simulated through the true system), the front door's message for a plan through overlapping
regions, the relaxations of ``benchmarks/flip.py`` (bnb's rebuilt
root bound against bnb's own, monotone in the stages fixed), and the committed answers in
``benchmarks/flip/`` re-simulated.
"""

from __future__ import annotations

import importlib.util
import json
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import hybridmpc as hm
from hybridmpc import examples as ex

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "benchmarks" / "flip"
REL, ABS = 1e-6, 1e-9

# the source's numbers (numeric_parameters.py), written out here as the source writes them
M, RADIUS, D, L, MU, G, H = 1.0, 0.1, 0.4, 0.3, 0.2, 10.0, 0.05
J = 0.4 * M * RADIUS ** 2
X_MAX = np.array([L, D - 2 * RADIUS, 1.2 * np.pi, L, D - 2 * RADIUS - 0.05, 2.0, 2.0, 10.0, 2.0, 2.0])
U_MAX = np.array([30.0, 30.0])
Q_SOURCE = np.diag([1.0, 1.0, 0.01, 1.0, 1.0, 1.0, 1.0, 0.01, 1.0, 1.0]) * 2.0  # with its cost's 1/2
R_SOURCE = np.diag([0.01, 0.001]) * 2.0
X0_SOURCE = np.array([0.0, 0.0, np.pi, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])  # table_3_data.py, figure_6.py


#: The source's model's warning (its ceiling regions overlap: test_only_the_sources_regions_overlap).
SOURCE_OVERLAP = r"system: the regions of modes 5 and 6 overlap"


def _flip(N: int, model: str = "opposing", **kw) -> hm.HorizonProblem:
    """The flip in ``model`` (``ceiling_friction``); the default model must not warn."""
    with warnings.catch_warnings():
        if model == "source":
            warnings.filterwarnings("ignore", SOURCE_OVERLAP, hm.ModelWarning)
        else:
            warnings.simplefilter("error", hm.ModelWarning)
        return ex.ball_and_paddle_flip(N, ceiling_friction=model, **kw)


def _script():
    spec = importlib.util.spec_from_file_location("flip_benchmark", ROOT / "benchmarks" / "flip.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def script():
    return _script()


# ---------------------------------------------------------------------------------------------
# the data against the source
# ---------------------------------------------------------------------------------------------
def test_the_setup_is_the_sources():
    p = _flip(ex.FLIP_HORIZON)
    assert p.horizon == 20 == ex.ball_and_paddle_flip.__defaults__[0]
    assert (p.nx, p.nu, p.system.n_modes) == (10, 2, 7)
    np.testing.assert_array_equal(ex.FLIP_X0, X0_SOURCE)
    # the source's 1/2 (x'Qx + u'Ru): (13) has no 1/2
    np.testing.assert_allclose(p.Q, Q_SOURCE / 2, rtol=0, atol=0)
    np.testing.assert_allclose(p.Rm, R_SOURCE / 2, rtol=0, atol=0)
    np.testing.assert_array_equal(p.P, np.zeros((10, 10)))
    np.testing.assert_allclose(p.x_hi, X_MAX, rtol=1e-15)
    np.testing.assert_allclose(p.x_lo, -X_MAX, rtol=1e-15)
    np.testing.assert_array_equal(p.u_hi, U_MAX)
    np.testing.assert_array_equal(p.u_lo, -U_MAX)
    assert not p.has_rate_limit
    # X_N = {0}: T of full rank
    assert p.terminal.shape[1] == 10 and np.linalg.matrix_rank(p.terminal) == 10
    # x0 inside the bounds (the source bounds x_0 .. x_(N-1), (13) x_1 .. x_N: the same set here)
    assert np.all(np.abs(ex.FLIP_X0) <= p.x_hi)
    # the modes are ball_and_paddle's, in either model; the models differ in modes 6 and 7 only
    src = _flip(3, "source").system
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", SOURCE_OVERLAP, hm.ModelWarning)
        base = {m: ex.ball_and_paddle(3, ceiling_friction=m).system for m in ("opposing", "source")}
    for i, (a, b, c) in enumerate(zip(p.system.modes, base["opposing"].modes, src.modes), start=1):
        for attr in ("A", "Bm", "c", "Ex", "Eum", "e"):
            np.testing.assert_array_equal(getattr(a, attr), getattr(b, attr))
            np.testing.assert_array_equal(getattr(c, attr), getattr(base["source"].modes[i - 1], attr))
        assert np.array_equal(a.c, c.c) == (i not in (6, 7)), i
    with pytest.raises(hm.ModelError, match="ceiling_friction: expected one of 'opposing', 'source'"):
        ex.ball_and_paddle_flip(3, ceiling_friction="along")


def test_overrides_and_lookup():
    p = ex.problem("ball_and_paddle_flip", 4, R=np.eye(2))
    assert p.horizon == 4 and np.linalg.matrix_rank(p.terminal) == 10 and np.allclose(p.Rm, np.eye(2))
    assert "ball_and_paddle_flip" not in ex.PROBLEMS  # not part of the sampled set
    factory, x0 = ex.BENCHMARKS["ball_and_paddle_flip"]
    assert factory is ex.ball_and_paddle_flip and np.array_equal(x0, ex.FLIP_X0)


def _next(x, u, ftf=0.0, fnf=0.0, ftc=0.0, fnc=0.0):
    """The source's symbolic update (pwa_dynamics.py) for given contact forces."""
    xb, yb, tb, xf, yf, xdb, ydb, tdb, xdf, ydf = x
    xdb1 = xdb + H * ftf / M - H * ftc / M
    ydb1 = ydb + H * fnf / M - H * fnc / M - H * G
    tdb1 = tdb + RADIUS * H * ftf / J + RADIUS * H * ftc / J
    xdf1, ydf1 = xdf + H * u[0], ydf + H * u[1]
    return np.array([xb + H * xdb1, yb + H * ydb1, tb + H * tdb1, xf + H * xdf1, yf + H * ydf1,
                     xdb1, ydb1, tdb1, xdf1, ydf1])


def _inside(mode, rng, n):
    """Up to ``n`` random (x, u) in the bounds and in ``mode``'s region."""
    out = []
    for _ in range(200 * n):
        x, u = rng.uniform(-X_MAX, X_MAX), rng.uniform(-U_MAX, U_MAX)
        if np.all(mode.Ex @ x + mode.Eum @ u <= mode.e):
            out.append((x, u))
            if len(out) == n:
                break
    return out


@pytest.mark.parametrize("model", ["opposing", "source"])
def test_the_modes_follow_the_sources_equations(model):
    """Mode 1 is the source's update without forces; in the contact modes the forces implied by the
    velocity change obey the source's contact laws (zero gap, zero slip when sticking, the friction
    cone; the ball's spin and slide tied by r / j). Sliding friction opposes the slip on the paddle
    in both models and on the ceiling in the default one; the source's ceiling friction
    (``ceiling_friction="source"``) pushes the contact point along its slip."""
    modes = _flip(3, model).system.modes
    rng = np.random.default_rng(0)
    for x, u in _inside(modes[0], rng, 5):
        np.testing.assert_allclose(modes[0].A @ x + modes[0].Bm @ u + modes[0].c, _next(x, u), atol=1e-12)
    for i, mode in enumerate(modes[1:], start=2):
        pts = _inside(mode, rng, 5)
        assert pts, f"mode {i}: no random point in its region"
        for x, u in pts:
            x1 = mode.A @ x + mode.Bm @ u + mode.c
            floor = i <= 4
            if floor:  # from dxdb = h ftf / m and dydb = h (fnf / m - g)
                ftf, fnf = M * (x1[5] - x[5]) / H, M * ((x1[6] - x[6]) / H + G)
                ref = _next(x, u, ftf=ftf, fnf=fnf)
                assert abs(x1[1] - x1[4]) <= 1e-12  # the gap closes
                slip, t, n = x1[5] + RADIUS * x1[7] - x1[8], ftf, fnf
            else:
                ftc, fnc = -M * (x1[5] - x[5]) / H, -M * ((x1[6] - x[6]) / H + G)
                ref = _next(x, u, ftc=ftc, fnc=fnc)
                assert abs(D - 2 * RADIUS - x1[1]) <= 1e-12
                slip, t, n = x1[5] - RADIUS * x1[7], ftc, fnc
            np.testing.assert_allclose(x1, ref, atol=1e-10)  # the spin is the one the forces give
            assert n >= -1e-9
            if i in (2, 5):
                assert abs(slip) <= 1e-10 and abs(t) <= MU * n + 1e-9
            else:  # sliding: the friction at the cone's edge, the slip of the region's sign
                assert abs(abs(t) - MU * n) <= 1e-9
                right = i in (3, 6)
                assert (slip >= -1e-10) if right else (slip <= 1e-10)
                # the friction's own effect on the slip (the same normal force, no friction)
                if floor:
                    x0 = _next(x, u, fnf=n)
                    free_slip = x0[5] + RADIUS * x0[7] - x0[8]
                else:
                    x0 = _next(x, u, fnc=n)
                    free_slip = x0[5] - RADIUS * x0[7]
                change = slip - free_slip
                # on the paddle it opposes the slip; on the ceiling too in the default model, while the
                # source's ftc = -+ mu fnc makes it act along the slip (why its modes 5, 6, 7 overlap)
                opposes = floor or model == "opposing"
                assert (change <= 1e-12) if right == opposes else (change >= -1e-12), (i, change)
                assert abs(change) > 1e-6  # the friction is not zero here


def test_only_the_sources_regions_overlap():
    """The default model's seven regions meet only on their boundaries within the bounds: no
    ModelWarning (the library's overlap LP, :func:`hybridmpc.boundaries.overlaps`, finds no pair), and
    no random (x, u) of the bounds lies inside two regions; the source's model overlaps in modes
    5-7 (its ModelWarning, the LP's pairs, sampled points inside two of those regions)."""
    from hybridmpc.boundaries import overlaps

    with warnings.catch_warnings():
        warnings.simplefilter("error", hm.ModelWarning)
        p = ex.ball_and_paddle(3)  # the check runs with the problem's bounds
        ex.ball_and_paddle_flip(3)
    with pytest.warns(hm.ModelWarning, match=SOURCE_OVERLAP):
        src = ex.ball_and_paddle(3, ceiling_friction="source")
    assert overlaps(p.system, p.x_lo, p.x_hi, p.u_lo, p.u_hi) == []
    found = overlaps(src.system, p.x_lo, p.x_hi, p.u_lo, p.u_hi)
    assert sorted((j, i) for i, j, _ in found) == [(5, 6), (5, 7), (6, 7)]
    rng = np.random.default_rng(3)
    n = 40000
    X = rng.uniform(p.x_lo, p.x_hi, (n, 10))
    X[: n // 2, 1] = p.x_hi[1] - rng.uniform(0, 0.02, n // 2)  # half of them near the ceiling
    U = rng.uniform(p.u_lo, p.u_hi, (n, 2))

    def interiors(system):
        return np.array([np.all(m.e - 1e-9 > X @ m.Ex.T + U @ m.Eum.T, axis=1) for m in system.modes])

    assert interiors(p.system).sum(axis=0).max() == 1  # some point in a region, none in two
    both = interiors(src.system)
    assert (both.sum(axis=0) > 1).sum() > 100 and not both[:4, both.sum(axis=0) > 1].any()


def test_the_cost_counts_x0_as_the_source_does():
    p = _flip(3)
    u = np.random.default_rng(1).uniform(-1, 1, (3, 2))
    ev = p.evaluate(ex.FLIP_X0, None, u)
    x = ev.states
    source = sum(0.5 * (x[t] @ Q_SOURCE @ x[t] + u[t] @ R_SOURCE @ u[t]) for t in range(3))  # utils.py, P = 0
    assert ev.cost == pytest.approx(source, rel=1e-12)


# ---------------------------------------------------------------------------------------------
# the harness
# ---------------------------------------------------------------------------------------------
def test_the_harness_runs_it_from_its_state():
    from hybridmpc.bench.problems import make_problem, n_sequences, problem_names, sample_instances

    assert problem_names(["ball_and_paddle_flip"]) == ("ball_and_paddle_flip",)
    assert "ball_and_paddle_flip" not in problem_names(["all"])
    with pytest.raises(hm.ModelError, match="did you mean 'ball_and_paddle_flip'"):
        problem_names(["ball_and_paddle_flp"])
    insts = sample_instances(3, seed=4, problem="ball_and_paddle_flip")
    assert len(insts) == 1 and insts[0].index == 0 and insts[0].u == () and insts[0].u_prev is None
    np.testing.assert_array_equal(insts[0].x0, ex.FLIP_X0)
    with warnings.catch_warnings():
        warnings.simplefilter("error", hm.ModelWarning)  # the default model does not overlap
        p = make_problem("exact", 5, "ball_and_paddle_flip")
    assert p.horizon == 5 and np.linalg.matrix_rank(p.terminal) == 10
    assert n_sequences("ball_and_paddle_flip", "exact", 5) == 7 ** 5


def test_the_bench_help_names_every_problem_and_benchmark():
    import argparse

    from hybridmpc.bench.cli import add_parser

    action = next(a for a in add_parser(argparse.ArgumentParser().add_subparsers())._actions if a.dest == "problem")
    assert "hybridmpc.examples.BENCHMARKS" in action.help
    for name in [*ex.PROBLEMS, *ex.BENCHMARKS]:
        assert name in action.help, name


def test_a_harness_run(tmp_path):
    from hybridmpc.bench import default_spec, run_benchmark

    spec = default_spec("openloop", horizons=[3], methods=["enumerate:daqp", "miqp:SCIP:hull"], variants=["exact"],
                        problems=["ball_and_paddle_flip"])
    run_benchmark(tmp_path, [spec], progress=False, report=False)
    df = pd.read_csv(tmp_path / "openloop.csv")
    assert set(df["problem"]) == {"ball_and_paddle_flip"} and len(df) == 2
    assert (df["status"] == "infeasible").all()  # x_N = 0 is out of reach in 3 steps: both agree
    assert np.allclose([[float(v) for v in s.split()] for s in df["x0"]], ex.FLIP_X0)


# ---------------------------------------------------------------------------------------------
# short horizons: the exact methods agree, every answer re-simulated
# ---------------------------------------------------------------------------------------------
#: States from which x_N = 0 is reachable in 3 steps: the ball 4 cm above the paddle rising (it
#: flies, then rests on the paddle: modes 1 2 2), 5 mm above it, resting on it 2 cm low.
STATES = [
    [0.0, 0.04, 0.0, 0.0, 0.0, 0.0, 0.3, 0.0, 0.0, 0.0],
    [0.0, 0.005, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    [0.0, -0.02, 0.0, 0.0, -0.02, 0.0, 0.0, 0.0, 0.0, 0.0],
]


def assert_resimulated(problem, x0, sol):
    ev = problem.evaluate(x0, None, sol.inputs)
    assert ev.violation <= 1e-6, (sol.method, ev.violation)
    assert np.abs(ev.states[-1]).max() <= 1e-6  # x_N = 0
    assert np.all(np.abs(ev.states[1:]) <= problem.x_hi + 1e-6)
    assert np.all(np.abs(sol.inputs) <= problem.u_hi + 1e-9)
    assert ev.cost == pytest.approx(sol.cost, rel=1e-9, abs=1e-12)


@pytest.fixture(scope="module")
def answers():
    p = _flip(3)
    out = []
    for x0 in STATES:
        x0 = np.array(x0)
        ref = p.solve(x0, method="enumerate")
        out.append((x0, ref, p.solve(x0, method="bnb")))
    return p, out


def test_enumerate_miqp_and_bnb_agree_at_n3(answers):
    p, rows = answers
    seen = set()
    for x0, ref, bnb in rows:
        assert ref.status == "optimal"
        sols = [ref, bnb] + [p.solve(x0, method="miqp", formulation=f, time_limit=20) for f in ("bigm", "hull")]
        for sol in sols:
            assert sol.status == "optimal", (sol.method, sol.status)
            assert sol.cost == pytest.approx(ref.cost, rel=REL, abs=ABS), (sol.method, sol.modes, ref.modes)
            assert_resimulated(p, x0, sol)
        seen.add(tuple(ref.modes))
    assert len(seen) >= 2  # in the air then on the paddle, and on the paddle throughout


def test_from_the_flips_state_n3_is_infeasible_for_every_method():
    p = _flip(3)
    for kw in ({"method": "enumerate"}, {"method": "miqp", "formulation": "hull", "time_limit": 20}):
        with pytest.raises(hm.InfeasibleError):
            p.solve(ex.FLIP_X0, **kw)


#: Ball and paddle states touching the ceiling, rising and sliding (right; left with spin): their
#: optima at N = 3 slide on the ceiling first (modes 6 1 1 and 7 1 1), the modes that differ
#: between the models.
CEILING_STATES = [
    [0.0, 0.19, 0.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0],
    [0.0, 0.19, 0.0, 0.0, 0.0, -1.0, 1.5, 2.0, 0.0, 0.0],
]


def test_every_method_agrees_on_ceiling_slides_at_n3():
    """The flip's modes (ball_and_paddle, no x_N = 0: out of reach from the ceiling in 3 steps):
    enumerate, bnb and miqp (bigm, hull) find the same optimum through a ceiling sliding mode, which
    the true system follows."""
    p = _flip(3, terminal=None)
    planned = set()
    for x0 in map(np.array, CEILING_STATES):
        ref = p.solve(x0, method="enumerate")
        planned.add(int(ref.modes[0]))
        for sol in [ref, p.solve(x0, method="bnb")] + [p.solve(x0, method="miqp", formulation=f, time_limit=20)
                                                       for f in ("bigm", "hull")]:
            assert sol.status == "optimal", (sol.method, sol.status)
            assert sol.cost == pytest.approx(ref.cost, rel=REL, abs=ABS), (sol.method, sol.modes, ref.modes)
            assert list(sol.modes) == list(ref.modes)
            ev = p.evaluate(x0, None, sol.inputs)
            assert ev.violation <= 1e-6 and ev.cost == pytest.approx(sol.cost, rel=1e-9)
    assert planned == {6, 7}


# ---------------------------------------------------------------------------------------------
# the front door's message for a plan the true system does not follow
# ---------------------------------------------------------------------------------------------
def test_a_plan_through_overlapping_regions_is_named_so():
    """The source's convex-hull answer (source.csv) planned through the source model's overlap
    (stage 3: mode 6 inside mode 5's region) is rejected as an overlap, a plan on a shared boundary
    (Coulomb friction's v = 0, owned by mode 1) as a boundary."""
    from hybridmpc.methods._common import BoundaryMismatch, finish

    path = DATA / "source.csv"
    if not path.exists():
        pytest.skip("benchmarks/flip/source.csv not written yet")
    df = pd.read_csv(path)
    row = df[(df["formulation"] == "CH") & (df["gurobi"] == "8.1.0")].iloc[0]
    p = _flip(ex.FLIP_HORIZON, "source")
    modes = np.array([int(m) for m in row["modes"].split()])
    u = np.array(json.loads(row["inputs"]))
    kw = dict(method="test", solver="none", status="optimal", solve_time=0.0)
    with pytest.raises(BoundaryMismatch, match=r"inside overlapping regions that the true system gives to other "
                                               r"modes .*at stage 3 mode 6's planned point lies \S+ inside the "
                                               r"region of mode 5, listed first"):
        finish(p, p.theta(ex.FLIP_X0, None), u, modes - 1, **kw)
    c = ex.coulomb_friction(1)
    with pytest.raises(BoundaryMismatch, match=r"planned modes \[2\] on region boundaries that the true system "
                                               r"gives to other modes \(\[1\]\): the dynamics jump there"):
        finish(c, c.theta(np.zeros(2), 0.0), np.zeros(1), [1], **kw)


# ---------------------------------------------------------------------------------------------
# the relaxations of benchmarks/flip.py
# ---------------------------------------------------------------------------------------------
def test_bnbs_root_bound_is_the_rebuilt_relaxation(answers, script):
    """k = 0 of the rebuilt node QP is bnb's own root bound (``extra['lower_bound']``); k = N is the
    optimum; fixing stages only raises it."""
    p, rows = answers
    for x0, ref, bnb in rows:
        modes = [int(m) for m in bnb.modes]
        values = [script.bnb_relaxation(p, modes, k, x0=x0)[0] for k in range(p.horizon + 1)]
        assert values[0] == pytest.approx(bnb.extra["lower_bound"], rel=1e-6, abs=1e-9)
        assert values[-1] == pytest.approx(ref.cost, rel=1e-6, abs=1e-9)
        assert all(b >= a - 1e-7 * max(1.0, abs(a)) for a, b in zip(values, values[1:]))


def test_mld_relaxations_bound_the_optimum_and_hull_is_tightest(answers, script):
    p, rows = answers
    for x0, ref, _ in rows:
        modes = [int(m) for m in ref.modes]
        vals = {f: [script.mld_relaxation(p, f, modes, k, x0=x0)[0] for k in range(p.horizon + 1)]
                for f in ("bigm", "hull")}
        root = hm.methods.miqp.root_relaxation(p, p.theta(x0, None), "bigm")
        assert vals["bigm"][0] == pytest.approx(root, rel=1e-6, abs=1e-9)  # k = 0 is the MIQP's root
        for f, v in vals.items():
            tol = 1e-6 * max(1.0, ref.cost)
            assert all(b >= a - tol for a, b in zip(v, v[1:])), (f, v)
            assert max(v) <= ref.cost + tol
            assert v[-1] == pytest.approx(ref.cost, rel=1e-5, abs=1e-8)
        assert all(h >= b - 1e-6 * max(1.0, ref.cost) for h, b in zip(vals["hull"], vals["bigm"]))


def _jump_and_return(N: int) -> hm.HorizonProblem:
    """x+ = x + 1 for x <= 0, x - 1 for x >= 0 (no input effect), x_N = 0: from x0 = 0 reachable
    only at even N, from x0 = 1 only at odd N."""
    from hybridmpc.systems import PWAMode, PWASystem

    modes = [PWAMode([[1.0]], [0.0], [1.0], [[1.0]], [0.0], [0.0], "x <= 0: x + 1"),
             PWAMode([[1.0]], [0.0], [-1.0], [[-1.0]], [0.0], [0.0], "x >= 0: x - 1")]
    return hm.HorizonProblem(PWASystem(modes), N, Q=1.0, R=1.0, rate_limit=None, input_bounds=(-1.0, 1.0),
                             state_bounds=(-3.0, 3.0), P=0.0, terminal=np.eye(1))


def test_the_hull_puts_the_terminal_equality_on_each_copy(monkeypatch):
    """'hull' writes T x_N = 0 on each mode's successor copy (as the source's CH does), in the
    directions of T's row space on the switched rows: valid (the MIQP's answers are enumeration's,
    here and at N = 3 on the flip above) and tighter than on their sum alone, which lets the copies
    cancel: from x0 = 0 at N = 1 and x0 = 1 at N = 2 (both infeasible) the sum's relaxation is
    feasible, the copies' is not."""
    from hybridmpc import mld
    from hybridmpc.methods.miqp import root_relaxation

    T = np.array([[1.0, 1.0, 0.0], [0.0, 1.0, 0.0]])
    np.testing.assert_allclose(np.abs(mld._copy_terminal(T, np.array([0]), 3)), [[1.0]])  # x0 = x1 = 0
    assert mld._copy_terminal(T[:1], np.array([0]), 3).shape == (0, 1)  # x0 + x1 = 0 says nothing of x0
    assert mld._copy_terminal(None, np.array([0, 2]), 3).shape == (0, 2)
    assert mld._copy_terminal(np.eye(10), np.array([0, 1, 5]), 10).shape == (3, 3)

    def roots(x0, N):
        p = _jump_and_return(N)
        return root_relaxation(p, p.theta(np.array([x0]), 0.0), "hull")

    for x0, N in ((0.0, 1), (1.0, 2), (0.0, 2), (1.0, 1)):
        p = _jump_and_return(N)
        try:
            ref = p.solve(np.array([x0]), 0.0, method="enumerate")
        except hm.InfeasibleError:
            ref = None
        for f in ("hull", "bigm"):
            if ref is None:
                with pytest.raises(hm.InfeasibleError):
                    p.solve(np.array([x0]), 0.0, method="miqp", formulation=f)
            else:
                assert p.solve(np.array([x0]), 0.0, method="miqp", formulation=f).cost == pytest.approx(ref.cost)
    copies = {(x0, N): roots(x0, N) for x0, N in ((0.0, 1), (1.0, 2), (0.0, 2), (1.0, 1))}
    monkeypatch.setattr(mld, "_copy_terminal", lambda T, s, nx: np.zeros((0, s.size)))
    summed = {key: roots(*key) for key in copies}
    for key in ((0.0, 1), (1.0, 2)):
        assert np.isnan(copies[key]) and np.isfinite(summed[key]), key
    for key in ((0.0, 2), (1.0, 1)):
        assert copies[key] >= summed[key] - 1e-9


# ---------------------------------------------------------------------------------------------
# the committed results
# ---------------------------------------------------------------------------------------------
def _runs() -> pd.DataFrame:
    path = DATA / "miqp.csv"
    if not path.exists():
        pytest.skip("benchmarks/flip/miqp.csv not written yet")
    return pd.read_csv(path)


def test_committed_answers_resimulate():
    """Every answer in miqp.csv, re-simulated from the flip's state through the true system of its
    row's model, meets the bounds and x_N = 0 and costs what the row says; per model, proven optima
    of different methods agree, and no answer is below a proven optimum or a proven bound."""
    df = _runs()
    assert set(df["model"]) <= {"opposing", "source"}
    answered = df[df["inputs"].notna()]
    for _, row in answered.iterrows():
        p = _flip(int(row["horizon"]), row["model"])
        u = np.array(json.loads(row["inputs"]))
        ev = p.evaluate(ex.FLIP_X0, None, u)
        assert ev.violation <= 1e-6, row[["method", "formulation", "horizon"]].tolist()
        assert np.abs(ev.states[-1]).max() <= 1e-6
        assert ev.cost == pytest.approx(float(row["cost"]), rel=1e-9)
        assert row["resim_violation"] <= 1e-6 and row["resim_terminal"] <= 1e-6
    for (_, N), g in df.groupby(["model", "horizon"]):
        opt = g[g["status"] == "optimal"]
        if len(opt):
            best = opt["cost"].min()
            assert opt["cost"].max() == pytest.approx(best, rel=1e-5)
            assert (g["cost"].dropna() >= best * (1 - 1e-6)).all()
        bounds = g[(g["method"] == "miqp") & g["bound"].notna() & (g["bound"].abs() < 1e19)]["bound"]
        if len(bounds) and g["cost"].notna().any():
            assert bounds.max() <= g["cost"].min() * (1 + 1e-6) + 1e-9
        if (g["status"] == "infeasible").any():  # an infeasible verdict: nobody found an answer
            assert g["cost"].isna().all(), N


def test_committed_bounds_are_consistent():
    path = DATA / "bounds.csv"
    if not path.exists():
        pytest.skip("benchmarks/flip/bounds.csv not written yet")
    df = pd.read_csv(path)
    for (_, N, name), g in df.groupby(["model", "horizon", "relaxation"]):
        g = g.sort_values("k")
        assert g["k"].tolist() == list(range(int(N) + 1))
        r = g["ratio"].to_numpy()
        ok = np.isfinite(r)
        assert np.all(np.diff(r[ok]) >= -1e-5), (N, name, r)  # fixing stages only raises the bound
        assert np.all(r[ok] <= 1 + 1e-5)  # a lower bound on the reference's cost
        assert r[-1] == pytest.approx(1.0, abs=1e-4)  # every stage fixed: the reference's sequence


def test_the_sources_answers_are_answers_of_our_model():
    """source.csv: each of the source's mode sequences solved again as our QP of that sequence in the
    source's model costs what the source's Gurobi reported (to its tolerances), and its plan meets
    the bounds, the regions and x_N = 0 when rolled out through its own modes."""
    path = DATA / "source.csv"
    if not path.exists():
        pytest.skip("benchmarks/flip/source.csv not written yet")
    from hybridmpc.methods.miqp import _sequence_qp

    df = pd.read_csv(path)
    df = df[df["modes"].notna()]
    assert len(df) >= 4
    p = _flip(ex.FLIP_HORIZON, "source")
    theta = p.theta(ex.FLIP_X0, None)
    for _, row in df.iterrows():
        modes = np.array([int(m) for m in row["modes"].split()])
        u, cost = _sequence_qp(p, theta, modes - 1)
        assert cost == pytest.approx(row["cost"], rel=1e-9)
        assert cost == pytest.approx(row["source_cost"], rel=1e-5)  # Gurobi's feasibility tolerance
        plan = p.evaluate_theta(theta, np.asarray(u).reshape(p.horizon, p.nu), modes=modes)
        assert plan.violation <= 1e-6 and np.abs(plan.states[-1]).max() <= 1e-6
        assert plan.cost == pytest.approx(cost, rel=1e-9)
