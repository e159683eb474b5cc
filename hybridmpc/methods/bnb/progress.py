"""Methods layer ('bnb'): progress of a long search -- nodes, incumbent, bound and gap -- while it runs.

The compiled search (:func:`.kernel.search`, which releases the GIL) writes its counters to a
small array at every node (:data:`LIVE` positions: the nodes popped, the incumbent's value, the
least bound of the nodes left open) and reads a stop request from it. While it runs, a thread of
this module reads the array every ``progress_every`` seconds and hands a :class:`Progress` to
the caller's ``progress`` function (option ``progress`` of method 'bnb'), or logs it (``progress
= True``: INFO records of the logger ``hybridmpc.methods.bnb``); a function that returns True
stops the search, which then returns its best answer and its proven gap (status 'user_limit'),
as a time limit does. A search without ``progress`` starts no thread.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections import namedtuple
from collections.abc import Callable, Iterator

import numpy as np

from ...errors import ModelError
from .rules import proven_gap

__all__ = ["Progress", "LIVE", "live_array", "watching", "check_progress"]

#: Positions in the search's live array (:func:`live_array`): written by the search at every node
#: (``nodes`` popped, ``incumbent`` the best leaf's value in the working unit's cost, ``bound`` the
#: least bound of the nodes left open), ``stop`` read by it (non-zero: stop now).
Live = namedtuple("Live", ("nodes", "incumbent", "bound", "stop"))
LIVE = Live(*range(len(Live._fields)))

#: What a ``progress`` function receives: ``nodes`` popped so far, the ``incumbent``'s cost (13)
#: (inf before the first feasible leaf), the proven lower ``bound`` on every mode sequence's cost,
#: their relative ``gap`` (:func:`.rules.proven_gap`) and the ``seconds`` since the search started.
Progress = namedtuple("Progress", ("nodes", "incumbent", "bound", "gap", "seconds"))

_LOG = logging.getLogger("hybridmpc.methods.bnb")


def live_array() -> np.ndarray:
    """A live array for :func:`.kernel.search` (nothing read from it but ``stop``: 0)."""
    out = np.zeros(len(Live._fields))
    out[LIVE.incumbent] = np.inf
    out[LIVE.bound] = -np.inf
    return out


def check_progress(progress, progress_every) -> None:
    """Validate the options ``progress`` (None, True or a callable) and ``progress_every`` (seconds > 0)."""
    if progress is not None and progress is not True and not callable(progress):
        raise ModelError(f"progress: expected a function of a Progress, True (log it) or None, got {progress!r}")
    if isinstance(progress_every, (bool, np.bool_)) or not isinstance(progress_every, (int, float, np.number)) \
            or not np.isfinite(progress_every) or progress_every <= 0:
        raise ModelError(f"progress_every: expected a positive number of seconds, got {progress_every!r}")


def _report(live: np.ndarray, scale: float, t0: float) -> Progress:
    incumbent = float(live[LIVE.incumbent]) * scale
    bound = min(float(live[LIVE.bound]) * scale, incumbent)
    return Progress(int(live[LIVE.nodes]), incumbent, bound, proven_gap(incumbent, bound), time.perf_counter() - t0)


@contextlib.contextmanager
def watching(live: np.ndarray, progress: Callable[[Progress], bool | None] | bool | None, every: float,
             scale: float = 1.0) -> Iterator[None]:
    """While the body runs a search on ``live``, report its :class:`Progress` every ``every``
    seconds to ``progress`` (True: log it; None: nothing, no thread), and request the search's
    stop when ``progress`` returns True (or raises: the error is raised here once the search has
    stopped). ``scale`` converts the search's values to the caller's
    cost units (the working unit squared)."""
    if progress is None:
        yield
        return
    done, t0, errors = threading.Event(), time.perf_counter(), []

    def watch() -> None:
        while not done.wait(every):
            report = _report(live, scale, t0)
            if progress is True:
                _LOG.info("bnb: %d nodes, incumbent %.6g, bound %.6g, gap %.3g, %.1f s", *report)
                continue
            try:
                stop = progress(report)
            except BaseException as exc:  # (raised again by the caller's thread, the search stopped)
                errors.append(exc)
                stop = True
            if stop:
                live[LIVE.stop] = 1.0
                return

    thread = threading.Thread(target=watch, name="hybridmpc-bnb-progress", daemon=True)
    thread.start()
    try:
        yield
    finally:
        done.set()
        thread.join()
    if errors:
        raise errors[0]
