"""Progress of a long 'bnb' search (:mod:`hybridmpc.methods.bnb.progress`): reported while it runs,
logged on request, and a progress function may stop it with its best answer and proven gap."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from hybridmpc import ModelError, examples
from hybridmpc.bench.problems import sample_instances

#: ball_and_paddle's first set state: about 25 000 nodes (seconds) at N = 10, 1 900 at N = 8.
STATE = sample_instances(1, problem="ball_and_paddle")[0]


def test_a_progress_function_sees_the_search_and_may_stop_it():
    problem = examples.ball_and_paddle(10)
    seen = []

    def progress(report):
        seen.append(report)
        return len(seen) == 3

    sol = problem.solve(STATE.x0, STATE.u_prev, method="bnb", progress=progress, progress_every=0.01)
    assert len(seen) == 3 and sol.status == "user_limit"
    assert [r.nodes for r in seen] == sorted(r.nodes for r in seen) and seen[0].nodes > 0
    assert all(r.bound <= r.incumbent and r.gap >= 0 and r.seconds > 0 for r in seen)
    assert [r.seconds for r in seen] == sorted(r.seconds for r in seen)
    # the answer is the best leaf found, its proven gap no larger than the last report's
    assert sol.extra["nodes"] >= seen[-1].nodes and 0 <= sol.extra["gap"] < np.inf
    assert sol.cost <= seen[-1].incumbent * (1 + 1e-7) and sol.cost * (1 - sol.extra["gap"]) >= seen[-1].bound - 1e-9


def test_a_search_reported_on_but_not_stopped_gives_the_same_answer(caplog):
    problem = examples.ball_and_paddle(8)
    plain = problem.solve(STATE.x0, STATE.u_prev, method="bnb")
    seen = []
    watched = problem.solve(STATE.x0, STATE.u_prev, method="bnb", progress=seen.append, progress_every=0.005)
    assert watched.status == plain.status == "optimal" and watched.cost == pytest.approx(plain.cost, rel=1e-9)
    assert seen and seen[-1].nodes <= watched.extra["nodes"]
    with caplog.at_level(logging.INFO, logger="hybridmpc.methods.bnb"):
        logged = problem.solve(STATE.x0, STATE.u_prev, method="bnb", progress=True, progress_every=0.005)
    assert logged.cost == pytest.approx(plain.cost, rel=1e-9) and logged.extra["nodes"] == plain.extra["nodes"]
    lines = [r.getMessage() for r in caplog.records if r.name == "hybridmpc.methods.bnb"]
    assert lines and all(line.startswith("bnb: ") and " nodes, incumbent " in line for line in lines)


def test_an_error_of_the_progress_function_stops_the_search_and_is_raised():
    def progress(report):
        raise RuntimeError("seen enough")

    with pytest.raises(RuntimeError, match="seen enough"):
        examples.ball_and_paddle(10).solve(STATE.x0, STATE.u_prev, method="bnb", progress=progress,
                                           progress_every=0.01)


@pytest.mark.parametrize("options, message", [
    ({"progress": "yes"}, "progress: expected a function of a Progress, True"),
    ({"progress": print, "progress_every": 0}, "progress_every: expected a positive number of seconds"),
    ({"progress": print, "progress_every": True}, "progress_every: expected a positive number of seconds"),
])
def test_bad_progress_options_are_refused(options, message):
    with pytest.raises(ModelError, match=message):
        examples.seron2005(3).solve(examples.SERON2005_X0, examples.SERON2005_U_PREV, method="bnb", **options)
