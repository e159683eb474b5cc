import numpy as np
import pytest

import hybridmpc as hm
from hybridmpc.systems import BacklashSystem


@pytest.fixture
def backlash():
    return hm.Backlash(slope=1.5, right=0.3, left=-0.2)


def test_backlash_function_regions(backlash):
    m, r, l = 1.5, 0.3, -0.2
    # pushing up: v = m(u - r)
    assert backlash(0.0, 1.0) == pytest.approx(m * (1.0 - r))
    assert backlash.region(0.0, 1.0) == 3
    # pushing down: v = m(u - l)
    assert backlash(0.0, -1.0) == pytest.approx(m * (-1.0 - l))
    assert backlash.region(0.0, -1.0) == 1
    # dead zone: v holds
    assert backlash(0.1, 0.2) == pytest.approx(0.1)
    assert backlash.region(0.1, 0.2) == 2


def test_pwa_form_matches_backlash_on_grid(backlash):
    """(4)-(6) with the paper's A_i ... W_i reproduce (3), boundaries included."""
    data = backlash.pwa()
    for z in np.linspace(-1, 1, 21):
        for u in np.concatenate([np.linspace(-1.5, 1.5, 31), [z / 1.5 + 0.3, z / 1.5 - 0.2]]):
            inside = [i for i, d in enumerate(data) if np.all(d["L"] * u + d["J"] * z <= d["W"] + 1e-12)]
            assert inside, (z, u)
            for i in inside:
                d = data[i]
                v = float(d["A"]) * z + float(d["B"]) * u + float(d["G"])
                assert v == pytest.approx(backlash(z, u), abs=1e-12)


def test_paper_matrices():
    b = hm.Backlash(1.0, 0.3, -0.3)
    d1, d2, d3 = b.pwa()
    assert (float(d1["A"]), float(d1["B"]), float(d1["G"])) == (0.0, 1.0, 0.3)
    np.testing.assert_allclose(d2["L"], [1.0, -1.0])
    np.testing.assert_allclose(d2["J"], [-1.0, 1.0])
    np.testing.assert_allclose(d2["W"], [0.3, 0.3])
    assert float(d3["G"]) == pytest.approx(-0.3)
    np.testing.assert_allclose(d3["W"], [-0.3])


def test_backlash_system_step_is_plant_after_backlash():
    plant = hm.examples.seron2005_plant()
    sys = BacklashSystem(plant, hm.examples.seron2005_backlash())
    x = np.array([0.1, 0.5, -0.2])
    for u in (-1.0, 0.2, 1.0):
        v = sys.backlash(0.1, u)
        np.testing.assert_allclose(sys.step(x, u), np.r_[v, plant.A @ x[1:] + plant.B * v])
        # and the PWA mode that contains (x, u) gives the same successor
        mode = sys.modes[sys.mode_of(x, u) - 1]
        np.testing.assert_allclose(mode.step(x, u), sys.step(x, u), atol=1e-12)


def test_terminal_weight_is_lyapunov_solution():
    problem = hm.examples.seron2005(3)
    A = problem.system.plant.A
    Pbar = problem.P[1:, 1:]
    np.testing.assert_allclose(A.T @ Pbar @ A + np.eye(2), Pbar, atol=1e-10)
    assert np.all(problem.P[0] == 0) and np.all(problem.P[:, 0] == 0)


def test_linear_plant_defaults_and_statespace():
    plant = hm.LinearPlant([[0.5, 0.1], [0.0, 0.3]], [1.0, 0.0])
    np.testing.assert_allclose(plant.C, [1.0, 0.0])
    control = pytest.importorskip("control")
    ss = control.ss([[0.5, 0.1], [0.0, 0.3]], [[1.0], [0.0]], [[1.0, 0.2]], [[0.0]], 1.0)
    p2 = hm.LinearPlant.from_statespace(ss)
    np.testing.assert_allclose(p2.C, [1.0, 0.2])
    np.testing.assert_allclose(p2.A, plant.A)


@pytest.mark.parametrize("kwargs, match", [
    (dict(A=[[1.1, 0], [0, 0.5]], B=[0, 1]), "A, B: expected a stabilisable pair"),
    (dict(A=[[1.0, 0], [0, 0.5]], B=[0, 1]), r"eigenvalue 1 of A \(\|lambda\| = 1 >= 1\)"),
    (dict(A=[[0.5, 0], [0, 0.5]], B=[[1, 0]]), r"B: expected shape \(2,\) or \(2, 1\), got \(1, 2\)"),
    (dict(A=[[0.5, 0, 0], [0, 0.5, 0]], B=[1, 0]), "A: expected a square"),
    (dict(A=[[0.5, 0], [0, 0.5]], B=[1, 0, 0]), r"B: expected shape \(2,\)"),
    (dict(A=[[0.5, 0], [0, 0.5]], B=[1, 0], C=[1]), r"C: expected shape \(2,\)"),
    (dict(A=[[np.nan, 0], [0, 0.5]], B=[1, 0]), "A: every entry must be finite"),
    (dict(A=[[0.5, 0], [0, 0.5]], B=[np.inf, 0]), "B: every entry must be finite"),
])
def test_linear_plant_rejects_bad_data(kwargs, match):
    with pytest.raises(hm.ModelError, match=match):
        hm.LinearPlant(**kwargs)


@pytest.mark.parametrize("kwargs, match", [
    (dict(slope=0.0, right=0.3, left=-0.3), "slope"),
    (dict(slope=-1.0, right=0.3, left=-0.3), "slope"),
    (dict(slope=1.0, right=0.0, left=-0.3), "right"),
    (dict(slope=1.0, right=0.3, left=0.1), "left"),
    (dict(slope=np.nan, right=0.3, left=-0.3), "slope"),
    (dict(slope=1.0, right=np.inf, left=-0.3), "right"),
])
def test_backlash_rejects_bad_data(kwargs, match):
    with pytest.raises(hm.ModelError, match=match):
        hm.Backlash(**kwargs)


def test_rollout_equals_step_by_step_simulation():
    from hybridmpc.examples import two_mode_pwa

    rng = np.random.default_rng(0)
    for system in (hm.examples.seron2005(3).system, two_mode_pwa(3).system):
        x0 = rng.uniform(-1, 1, system.nx)
        u = rng.uniform(-1, 1, 6)
        x = [x0]
        for uk in u:
            x.append(system.step(x[-1], uk))
        np.testing.assert_allclose(system.rollout(x0, u), np.array(x), atol=1e-12)


def test_lifted_response_matches_the_recursion():
    plant = hm.examples.seron2005_plant()
    rng = np.random.default_rng(1)
    for N in (1, 4, 9):
        Phi, Gamma = plant.lifted(N)
        assert plant.lifted(N)[0] is Phi  # cached per horizon
        xi, v = rng.normal(size=plant.n), rng.normal(size=N)
        states = [xi]
        for vk in v:
            states.append(plant.A @ states[-1] + plant.B * vk)
        np.testing.assert_allclose(Phi @ xi + Gamma @ v, np.concatenate(states[1:]), atol=1e-12)
        with pytest.raises(ValueError):
            Gamma[0, 0] = 1.0  # read-only: the cache cannot be corrupted by a caller
