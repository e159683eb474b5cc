"""The main job reproduces what Section 4 shows."""

import numpy as np
import pandas as pd
import pytest

import hybridmpc as hm
from hybridmpc.cli import main
from hybridmpc.control import LinearMPCController, RecedingHorizonController
from hybridmpc.simulate import SimulationError, simulate


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce")
    code = main(["reproduce", "--out", str(out), "--controllers",
                 "linear-no-backlash", "linear-with-backlash", "rhoptc"])
    assert code == 0
    return out, pd.read_csv(out / "trajectories.csv")


def test_files_and_columns(run):
    out, traj = run
    for name in ("trajectories.csv", "summary.csv", "fig3_linear_no_backlash.png",
                 "fig4_linear_with_backlash.png", "fig5_rhoptc.png", "fig7_outputs.png"):
        assert (out / name).stat().st_size > 0
    expected = {"controller", "k", "y", "u", "v", "z", "xi1", "xi2", "stage_cost", "solve_time", "modes"}
    assert expected <= set(traj.columns)
    assert traj.groupby("controller").size().to_dict() == {
        "linear-no-backlash": 40, "linear-with-backlash": 40, "rhoptc": 40}


def test_paper_claims(run):
    _, traj = run
    y = {name: f["y"].to_numpy() for name, f in traj.groupby("controller")}
    # the uncompensated loop settles into a limit cycle
    assert np.ptp(y["linear-with-backlash"][20:40]) >= 0.3
    # RHOptC removes it
    assert np.max(np.abs(y["rhoptc"][15:])) <= 1e-3
    # the linear loop without backlash converges
    assert np.max(np.abs(y["linear-no-backlash"][15:])) <= 1e-6


def test_rhoptc_trajectory_consistent_with_backlash(run):
    _, traj = run
    f = traj[traj.controller == "rhoptc"]
    blk = hm.examples.seron2005_backlash()
    z, u, v = f["z"].to_numpy(), f["u"].to_numpy(), f["v"].to_numpy()
    np.testing.assert_allclose(v, [blk(zk, uk) for zk, uk in zip(z, u)], atol=1e-12)
    np.testing.assert_allclose(z[1:], v[:-1], atol=1e-12)
    assert np.all(np.abs(np.diff(np.r_[0.0, u])) <= 1.0 + 1e-7)


def test_bypass_backlash_means_v_equals_u():
    problem = hm.examples.seron2005(3)
    frame = simulate(problem.system, LinearMPCController.like(problem), [0, 1, 1], 0.0, 5, backlash_in_loop=False)
    np.testing.assert_allclose(frame.v, frame.u)


def test_simulation_error_keeps_rows():
    problem = hm.examples.seron2005(3)

    class Failing(RecedingHorizonController):
        calls = 0

        def __call__(self, x, u_prev):
            Failing.calls += 1
            if Failing.calls == 4:
                raise hm.InfeasibleError("forced")
            return super().__call__(x, u_prev)

    with pytest.raises(SimulationError, match="step 3") as info:
        simulate(problem.system, Failing(problem), [0, 1, 1], 0.0, 10)
    assert len(info.value.frame) == 3


def test_cli_error_is_reported(tmp_path, capsys):
    assert main(["reproduce", "--out", str(tmp_path), "--controllers", "nope"]) == 2
    assert "controllers: unknown" in capsys.readouterr().err
