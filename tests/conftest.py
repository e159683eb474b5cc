"""Shared fixtures (helpers that are not fixtures live in helpers.py)."""

from __future__ import annotations

import pytest
from helpers import COMMIT

import hybridmpc as hm


@pytest.fixture(scope="session")
def paper_problems():
    """seron2005 problems for N = 2 ... 5 (exact), shared so their caches are built once."""
    return {N: hm.examples.seron2005(N) for N in range(2, 6)}


@pytest.fixture
def fixed_commit(monkeypatch):
    """The bench records ``helpers.COMMIT`` as its commit."""
    from hybridmpc.bench import report

    monkeypatch.setattr(report, "_git", lambda: dict(COMMIT))
