"""Methods layer: what the compiled methods share -- the notice before numba's first compilation, the fastmath flags.

Imported only by the numba modules (:mod:`.bnb.kernel`, :mod:`.svd.kernel`), so it loads numba
only when a compiled method runs.
"""

from __future__ import annotations

from numba.core import event

__all__ = ["watch_compilation", "FASTMATH"]

#: numba's ``fastmath`` flags of the branch and bound's QP code: reassociation (dot products
#: vectorised) and fused multiply-adds. Not ``nnan``/``ninf``: the code tests for inf and nan.
#: Measured on the paper's problem with ``python benchmarks/bnb_open_loop.py`` (run back to back
#: without and with the flags): N = 10 0.176 -> 0.163 ms, N = 20 0.509 -> 0.417 ms median.
FASTMATH = {"reassoc", "contract"}  # (numba takes a set, not a frozenset)

# Reference counting. numba counts references to every array it holds in a variable with atomic
# increments and decrements (``NRT_incref`` / ``NRT_decref``): an argument on entry, an element
# of a tuple unpacked, a row view, each array parameter of an inlined function. In the branch and
# bound's tiny QPs that was 45 % of the time of a solve (``perf record`` of 6000 persistent N = 5
# solves, commit edb0d8e). The functions that allocate nothing (the Goldfarb-Idnani steps and
# solves, the node QPs, the tree helpers) are compiled with ``_nrt=False`` -- numba's option
# without reference counting, for code that creates no array -- and are called, not inlined:
# ``python benchmarks/bnb_open_loop.py`` (with the rows compressed, ``Tables.Cs``; back to back
# against edb0d8e) N = 10 0.162 -> 0.106 ms median.


class _OnFirstCompile(event.Listener):
    """Calls ``callback`` once, before numba's first compilation while installed ("numba:compile"
    fires only when numba compiles, not when it loads a function from its on-disk cache)."""

    def __init__(self, callback) -> None:
        self.callback = callback
        self.fired = False

    def on_start(self, ev) -> None:
        if not self.fired:
            self.fired = True
            self.callback()

    def on_end(self, ev) -> None:
        pass


def watch_compilation(callback):
    """A context manager under which ``callback()`` runs before the first numba compilation."""
    return event.install_listener("numba:compile", _OnFirstCompile(callback))
