"""Bench layer: the result files -- their columns, the text of a value, and the resumable CSV store.

:class:`CsvStore` is an append-only CSV keyed by some columns that survives interruption (a torn
last line, damaged or repeated rows) and reads rows of older schemas and vocabularies
(:func:`legacy_row`): rows without the ``formulation`` or the ``problem`` column (then always the
paper's ``seron2005``), and the row status ``time_limit`` of earlier runs, now
:mod:`hybridmpc.status`'s ``user_limit``.
"""

from __future__ import annotations

import contextlib
import csv
import io
import math
import os
from collections import OrderedDict
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..status import NAMES, USER_LIMIT
from .suites import LEGACY_FORMULATION, LEGACY_PROBLEM

__all__ = [
    "OPEN_COLUMNS", "CLOSED_COLUMNS", "REF_COLUMNS", "TRAJ_COLUMNS", "TIMING_COLUMNS", "KEY_COLUMNS",
    "PEER_COLUMNS", "SUITE_COLUMNS", "LEGACY_STATUSES", "CsvStore", "legacy_row", "fmt", "to_float", "check_out",
    "prepare_out",
]

# ----------------------------------------------------------------------------------------------
# schema
# ----------------------------------------------------------------------------------------------
_BASE_KEY = ["suite", "problem", "method", "solver", "formulation", "variant", "horizon", "instance", "seed"]
#: Key columns of each output file: a row is finished when a row with its key is in the file.
KEY_COLUMNS = {
    "openloop": _BASE_KEY + ["time_limit_s"],
    "scaling": _BASE_KEY + ["time_limit_s"],
    "peers": _BASE_KEY + ["time_limit_s"],
    "closedloop": _BASE_KEY + ["controller", "steps"],
    "references": ["kind", "problem", "variant", "horizon", "instance", "seed", "steps"],
    "trajectories": _BASE_KEY + ["controller", "steps", "k"],
}
#: Columns of ``openloop.csv`` and ``scaling.csv``.
OPEN_COLUMNS = KEY_COLUMNS["openloop"] + [
    "x0", "u_prev", "n_sequences", "status", "cost", "exact_cost", "gap", "reference", "solve_time_s",
    "method_time_s", "build_time_s", "warmup_time_s", "n_qp", "n_pruned", "nodes", "root_value", "root_gap", "u0",
    "modes", "violation", "message",
]
#: Columns of ``peers.csv`` (:mod:`hybridmpc.bench.peers`): the open-loop columns with ``verdict``
#: (the answer checked against the exact reference) and the spread of the row's timed solves
#: (``solve_time_s`` is their median), without the MIQP root relaxation.
PEER_COLUMNS = KEY_COLUMNS["peers"] + [
    "x0", "u_prev", "n_sequences", "status", "verdict", "cost", "exact_cost", "gap", "reference", "solve_time_s",
    "solve_time_p95_s", "solve_time_max_s", "n_timed", "method_time_s", "build_time_s", "warmup_time_s", "n_qp",
    "n_pruned", "nodes", "u0", "modes", "violation", "message",
]
#: Columns of ``closedloop.csv``.
CLOSED_COLUMNS = KEY_COLUMNS["closedloop"] + [
    "x0", "u_prev", "status", "cost", "exact_cost", "gap", "reference", "settle_steps", "y_final",
    "solve_time_s", "step_time_p95_s", "step_time_p99_s", "step_time_max_s", "total_solve_time_s", "wall_time_s",
    "method_time_median_s", "method_time_p99_s", "method_time_max_s", "nodes_median", "nodes_p99", "nodes_max",
    "build_time_s", "warmup_time_s", "fallback_rate", "steps_done", "message",
]
#: Columns of ``references.csv`` (the exact cost of each instance, computed once).
REF_COLUMNS = KEY_COLUMNS["references"] + [
    "x0", "u_prev", "exact_cost", "reference", "status", "solve_time_s", "message",
]
#: Columns of ``closedloop_trajectories.csv`` (one row per step of each closed loop).
TRAJ_COLUMNS = KEY_COLUMNS["trajectories"] + ["y", "u", "v", "z", "x", "stage_cost", "solve_time_s", "method_time_s",
                                              "nodes", "modes", "fallback"]
#: Columns that measure time (they differ between runs; everything else is reproducible).
TIMING_COLUMNS = frozenset({
    "solve_time_s", "method_time_s", "build_time_s", "warmup_time_s", "step_time_p95_s", "step_time_max_s",
    "total_solve_time_s", "wall_time_s", "solve_time_p95_s", "solve_time_max_s", "n_timed", "step_time_p99_s",
    "method_time_median_s", "method_time_p99_s", "method_time_max_s",
})

#: Columns of each suite's file, by suite name.
SUITE_COLUMNS = {"openloop": OPEN_COLUMNS, "scaling": OPEN_COLUMNS, "closedloop": CLOSED_COLUMNS,
                 "peers": PEER_COLUMNS}

#: Row statuses of earlier runs -> their :mod:`hybridmpc.status` name (mapped when a file is read).
LEGACY_STATUSES = {"time_limit": NAMES[USER_LIMIT]}


# ----------------------------------------------------------------------------------------------
# values and legacy rows
# ----------------------------------------------------------------------------------------------
def legacy_row(row: dict, header: Sequence[str]) -> None:
    """Bring a row read from a file (``header``: the file's columns) to the current schema, in place.

    * Rows written before the ``formulation`` column: every 'miqp' row then was 'bigm', and its
      ``nodes`` was CVXPY's ``num_iters`` (SCIP's LP iterations, not a node count): dropped.
    * Statuses of :data:`LEGACY_STATUSES` (``time_limit``) become their current name (``user_limit``).
    * 'svd' rows written before they carried their interior rule in ``formulation``: the rule then
      was always 'analytic'.
    * Rows written before the ``problem`` column: the problem then was always the paper's
      (:data:`~hybridmpc.bench.problems.LEGACY_PROBLEM`).
    """
    if "problem" not in header:
        row["problem"] = LEGACY_PROBLEM
    if row.get("method") == "svd" and not row.get("formulation"):
        row["formulation"] = "analytic"
    if "formulation" not in header and row.get("method") == "miqp":
        row["formulation"] = LEGACY_FORMULATION
        if "nodes" in row:
            row["nodes"] = ""
    status = row.get("status")
    if status in LEGACY_STATUSES:
        row["status"] = LEGACY_STATUSES[status]


def fmt(v: Any) -> str:
    """The CSV text of a value (also used to build keys, so that keys match what was written)."""
    if v is None:
        return ""
    if isinstance(v, (bool, np.bool_)):
        return "True" if v else "False"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        f = float(v)
        return "" if math.isnan(f) else repr(f)
    if isinstance(v, (tuple, list, np.ndarray)):
        return " ".join(fmt(x) for x in v)
    return str(v).replace("\r", " ").replace("\n", " ")


def to_float(s: str) -> float:
    """The float of a CSV field (NaN when empty or not a number)."""
    try:
        return float(s)
    except (TypeError, ValueError):
        return float("nan")


# ----------------------------------------------------------------------------------------------
# the output directory
# ----------------------------------------------------------------------------------------------
def check_out(path: str | os.PathLike, flag: str = "--out") -> Path:
    """``path`` as a Path, or a one-line :class:`~hybridmpc.ModelError` naming ``flag`` when it
    cannot be a directory (it, or the nearest existing parent, is a file). Creates nothing."""
    from ..errors import ModelError

    p = Path(path)
    if p.exists():
        if not p.is_dir():
            raise ModelError(f"{flag} {path}: exists and is not a directory")
        return p
    parent = p.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if parent.exists() and not parent.is_dir():
        raise ModelError(f"{flag} {path}: cannot create it, {parent} is a file")
    return p


def prepare_out(path: str | os.PathLike, flag: str = "--out") -> Path:
    """Create the output directory ``path`` (with its parents) and check that a file can be
    written there; a one-line :class:`~hybridmpc.ModelError` naming ``flag`` otherwise, and
    then nothing is left behind (directories created here are removed)."""
    from ..errors import ModelError

    p = check_out(path, flag)
    missing = []
    q = p
    while not q.exists() and q != q.parent:
        missing.append(q)
        q = q.parent
    probe = p / f".hybridmpc-write-test-{os.getpid()}"
    try:
        p.mkdir(parents=True, exist_ok=True)
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        for d in missing:  # deepest first
            with contextlib.suppress(OSError):
                d.rmdir()
        raise ModelError(f"{flag} {path}: cannot write there ({exc.strerror or exc})") from None
    return p


# ----------------------------------------------------------------------------------------------
# resumable CSV
# ----------------------------------------------------------------------------------------------
class CsvStore:
    """An append-only CSV keyed by some columns, safe against interruption.

    On opening an existing file: a partial last line (a write cut short) is dropped, lines with
    the wrong number of fields and repeated keys are dropped (first kept), a header with other
    columns is mapped onto ``columns`` by name and ``fill`` upgrades old rows; the file is
    rewritten atomically if anything changed. :meth:`append` writes one complete line and flushes it.

    Parameters
    ----------
    path : Path
    columns : list of str
    key_columns : list of str
        Subset of ``columns`` identifying a row.
    fill : callable, optional
        ``fill(row, header)`` brings each row read from the file (``header``: the file's columns)
        to the current schema or vocabulary, in place, before its key is taken (e.g.
        :func:`legacy_row`); the file is rewritten when it changed a row.
    """

    def __init__(self, path: Path, columns: Sequence[str], key_columns: Sequence[str],
                 fill: Callable[[dict, Sequence[str]], None] | None = None) -> None:
        self.path = Path(path)
        self.columns = list(columns)
        self.key_columns = list(key_columns)
        self.fill = fill
        self.rows: OrderedDict[tuple[str, ...], dict[str, str]] = OrderedDict()
        self.dropped = 0
        self._load()
        self._fh = open(self.path, "a", newline="", encoding="utf-8")  # noqa: SIM115 (kept open; closed by close())

    # keys -------------------------------------------------------------------------------------
    def key(self, row: dict) -> tuple[str, ...]:
        """The key of a row (Python values or CSV strings)."""
        return tuple(fmt(row.get(c)) for c in self.key_columns)

    def __contains__(self, key: tuple[str, ...]) -> bool:
        return key in self.rows

    def __len__(self) -> int:
        return len(self.rows)

    # io ---------------------------------------------------------------------------------------
    def _line(self, values: Sequence[str]) -> str:
        buf = io.StringIO()
        csv.writer(buf, lineterminator="\n").writerow(values)
        return buf.getvalue()

    def _load(self) -> None:
        if not self.path.exists():
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._rewrite()
            return
        raw = self.path.read_bytes()
        cut = raw.rfind(b"\n")
        complete = raw[:cut + 1] if cut >= 0 else b""
        changed = len(complete) != len(raw)
        self.dropped += int(changed)
        records = list(csv.reader(io.StringIO(complete.decode("utf-8", errors="replace"))))
        if not records:
            self._rewrite()
            return
        header, body = records[0], records[1:]
        if header != self.columns:
            changed = True
        for rec in body:
            if len(rec) != len(header):
                self.dropped += 1
                changed = True
                continue
            row = dict(zip(header, rec))
            row = {c: row.get(c, "") for c in self.columns}
            if self.fill is not None:
                before = dict(row)
                self.fill(row, header)
                changed = changed or row != before
            k = self.key(row)
            if k in self.rows:
                self.dropped += 1
                changed = True
                continue
            self.rows[k] = row
        if changed:
            self._rewrite()

    def _rewrite(self, order: Iterable[tuple[str, ...]] | None = None) -> None:
        rows = list(self.rows.values()) if order is None else [self.rows[k] for k in order]
        tmp = self.path.with_name(self.path.name + ".tmp")
        with open(tmp, "w", newline="", encoding="utf-8") as fh:
            fh.write(self._line(self.columns))
            for row in rows:
                fh.write(self._line([row[c] for c in self.columns]))
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, self.path)

    def append(self, row: dict) -> bool:
        """Append a row (False, and nothing written, when its key is already there)."""
        values = {c: fmt(row.get(c)) for c in self.columns}
        k = self.key(values)
        if k in self.rows:
            return False
        self._fh.write(self._line([values[c] for c in self.columns]))
        self._fh.flush()
        self.rows[k] = values
        return True

    def finalize(self, order: Sequence[tuple[str, ...]], keep: Callable[[dict], bool] | None = None) -> None:
        """Rewrite the file with the rows of ``order`` first, in that order, then the others.

        Parameters
        ----------
        order : keys in canonical order (keys not in the file are ignored).
        keep : optional filter; rows for which it is False are removed.
        """
        if keep is not None:
            for k in [k for k, r in self.rows.items() if not keep(r)]:
                del self.rows[k]
        rank = {k: i for i, k in enumerate(order)}
        keys = sorted(self.rows, key=lambda k: (0, rank[k]) if k in rank else (1, 0))
        self._fh.close()
        self._rewrite(keys)
        self.rows = OrderedDict((k, self.rows[k]) for k in keys)
        self._fh = open(self.path, "a", newline="", encoding="utf-8")  # noqa: SIM115 (kept open; closed by close())

    def close(self) -> None:
        """Flush to disk and close."""
        if not self._fh.closed:
            self._fh.flush()
            with contextlib.suppress(OSError):
                os.fsync(self._fh.fileno())
            self._fh.close()


