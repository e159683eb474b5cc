"""The method registry (hybridmpc.methods): records that match their implementations, one front door."""

from __future__ import annotations

import inspect

import pytest

import hybridmpc as hm
from hybridmpc.methods import REGISTRY, get


@pytest.mark.parametrize("name", list(REGISTRY))
def test_record_matches_the_implementation(name):
    """The options and defaults a record declares are the implementation's keyword arguments."""
    record = REGISTRY[name]
    params = inspect.signature(record.run).parameters
    keywords = {k: p.default for k, p in params.items() if k not in ("problem", "theta", "solver")}
    assert all(p.kind is not p.VAR_KEYWORD for p in params.values()), "methods take no **options"
    declared = dict(record.options) | ({"time_limit": None} if record.time_limit else {})
    assert keywords == declared


def test_exact_methods_and_names():
    assert hm.EXACT_METHODS == ("enumerate", "miqp", "bnb")
    assert tuple(REGISTRY) == hm.METHODS and all(REGISTRY[m].exact for m in hm.EXACT_METHODS)
    assert not REGISTRY["svd"].exact


def test_front_door_and_delegate_agree():
    problem = hm.examples.seron2005(3)
    a = hm.solve(problem, [0.0, 1.0, 1.0], 0.0, method="enumerate", solver="daqp")
    b = problem.solve([0.0, 1.0, 1.0], 0.0, method="enumerate", solver="daqp")
    assert a.cost == b.cost and (a.modes == b.modes).all()


def test_unknown_method_suggests_the_closest():
    with pytest.raises(hm.ModelError, match=r"did you mean 'enumerate'"):
        get("enumarate")
