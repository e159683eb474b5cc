"""First-use compilations: every compilation announced once per process with its measured
duration, by one mechanism (:func:`hybridmpc._compile.compiling`), a cached compilation loaded
without a notice, a stale numba cache purged, and ``hybridmpc prepare``
(:func:`hybridmpc.methods.compile_ahead`) compiling each part ahead.

The fast tests use stub "numba:compile" events; the one from an empty cache runs in fresh
processes and is marked slow (about a minute of CPU)."""

from __future__ import annotations

import logging
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from numba.core import event

import hybridmpc as hm
from hybridmpc import _compile
from hybridmpc.cli import PREPARE_SECONDS, main
from hybridmpc.methods import COMPILED_PARTS, compile_ahead
from hybridmpc.methods.bnb import compiled_step, kernel
from hybridmpc.methods.svd import kernel as svd_kernel

#: (part, seconds, logger) of each compiled part, in the order a session meets them.
PARTS = [(kernel.COMPILING, kernel.COMPILE_SECONDS, "hybridmpc.methods.bnb"),
         (compiled_step.COMPILING, compiled_step.COMPILE_SECONDS, "hybridmpc.methods.bnb"),
         (svd_kernel.COMPILING, svd_kernel.COMPILE_SECONDS, "hybridmpc.methods.svd")]
#: The same in the order of ``hybridmpc prepare`` (:data:`hybridmpc.methods.COMPILED_PARTS`): the
#: control step last, compiled meanwhile by the search's child process.
PREPARED = [PARTS[0], PARTS[2], PARTS[1]]
NOTICE = re.compile(r"hybridmpc: compiling (.+?) \(about (\d+-\d+) s on 2 idle cores, once; cached in (.+); "
                    r"`hybridmpc prepare` compiles every compiled method ahead\)")


def _fake_compile() -> None:
    """What numba signals when it compiles a function (a stub: nothing is compiled)."""
    with event.trigger_event("numba:compile", data={"dispatcher": None, "args": (), "return_type": None}):
        pass


@pytest.fixture
def fresh_process(monkeypatch):
    """As if nothing had been announced in this process yet."""
    monkeypatch.setattr(_compile, "_ANNOUNCED", set())


def _seconds(quoted: str) -> tuple[int, int]:
    """The notice's "10-23" as (10, 23)."""
    low, high = quoted.split("-")
    return int(low), int(high)


def _notices(caplog) -> list[tuple[str, str, str, str]]:
    """(part, seconds, cache dir, logger) of each notice logged."""
    out = []
    for r in caplog.records:
        m = NOTICE.fullmatch(r.getMessage())
        assert m, r.getMessage()
        out.append((*m.groups(), r.name))
    return out


def test_a_compilation_is_announced_once_per_process_and_part(fresh_process, caplog):
    with caplog.at_level(logging.WARNING):
        with _compile.compiling("part A", (8.4, 12.4), lambda: "/cache/a"):
            _fake_compile()
            _fake_compile()  # one compilation after another: one notice
        with _compile.compiling("part A", (8.4, 12.4), lambda: "/cache/a"):
            _fake_compile()  # the same part again: announced already in this process
        with _compile.compiling("part B", (2, 3), "/cache/b", "hybridmpc.methods.svd"):
            pass  # nothing compiled (e.g. loaded from the cache): no notice
        with _compile.compiling("part B", (2, 3), "/cache/b", "hybridmpc.methods.svd"):
            _fake_compile()
    assert _notices(caplog) == [("part A", "8-12", "/cache/a", "hybridmpc.methods"),
                                ("part B", "2-3", "/cache/b", "hybridmpc.methods.svd")]


def test_each_compiled_part_is_announced_with_its_measured_duration(fresh_process, caplog, monkeypatch):
    """The hooks of the four parts, each driven by a stub compilation where numba would compile."""

    class Stub:
        overloads: dict = {}

        def compile(self, sig):
            _fake_compile()

    monkeypatch.setattr(kernel, "_compile_search", lambda: _fake_compile())
    monkeypatch.setattr(kernel, "compile_aside", lambda parts: False)  # (no child process)
    monkeypatch.setattr(compiled_step, "step_signatures", lambda: ((Stub(), ()),))
    with caplog.at_level(logging.WARNING):
        kernel.compile_search()  # the first compiled 'bnb' solve
        kernel.compile_search()  # ... and a later one in the same process
        compiled_step.compile_step()  # the first CompiledStep (BnBController, BnBSolver)
        with svd_kernel.compiling():  # the first 'svd' solve or SVDController
            _fake_compile()
    got = _notices(caplog)
    assert [(part, _seconds(seconds), logger) for part, seconds, _, logger in got] == PARTS
    assert [where for _, _, where, _ in got] == [kernel.cache_dir()] * 2 + [svd_kernel.cache_dir()]


def test_compile_ahead_reports_each_part():
    """In-process (compiling what the cache lacks): one Compiled per part, in order; run again,
    every part is already there."""
    parts = compile_ahead()
    assert [(p.part, p.expected) for p in parts] == [(part, seconds) for part, seconds, _ in PREPARED]
    assert all(Path(p.cache_dir).is_dir() and p.seconds >= 0 for p in parts)
    seen = []
    again = compile_ahead(progress=seen.append)
    assert again == seen and [p.part for p in again] == [p.part for p in parts]
    assert not any(p.compiled for p in again)
    assert [p.part for p in compile_ahead(parts=["svd"])] == [svd_kernel.COMPILING]


def test_compile_ahead_refuses_an_unknown_part():
    from hybridmpc import ModelError

    with pytest.raises(ModelError, match=r"parts: unknown \['bnbb'\]"):
        compile_ahead(parts=["bnbb"])
    assert list(COMPILED_PARTS) == ["bnb", "svd", "bnb-step"]


def test_prepare_command_reports_each_part(capsys):
    assert main(["prepare"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("hybridmpc prepare: compiling (or loading from numba's cache)")
    assert [re.fullmatch(r"  (.+): (compiled|loaded from the cache) in \d+\.\d s", line).group(1)
            for line in out[1:-1]] == [part for part, _, _ in PREPARED]
    assert re.fullmatch(r"hybridmpc prepare: ready in \d+\.\d s \(\d of 3 parts compiled; cached in .+\)", out[-1])


def test_prepare_help_quotes_the_measured_duration(capsys):
    with pytest.raises(SystemExit):
        main(["prepare", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    about = f"about {PREPARE_SECONDS[0]}-{PREPARE_SECONDS[1]} s"
    assert f"{about} from an empty cache" in text and "NUMBA_CACHE_DIR" in text
    with pytest.raises(SystemExit):
        main(["--help"])
    assert about in " ".join(capsys.readouterr().out.split())


#: A first session: two 'bnb' solves and controllers on two problems, two 'svd' solves.
SESSION = """
import hybridmpc as hm
from hybridmpc.control import BnBController
x, u = hm.examples.SERON2005_X0, hm.examples.SERON2005_U_PREV
for N in (5, 4):
    p = hm.examples.seron2005(N)
    p.solve(x, u, method="bnb")
    BnBController(p)(x, u)
    hm.examples.seron2005(N, restricted=True).solve(x, u, method="svd")
print("done")
"""


@pytest.mark.slow
def test_from_an_empty_cache_each_compilation_is_announced_once(tmp_path):
    """Fresh processes on an empty NUMBA_CACHE_DIR: a first session announces each part it
    compiles once; ``prepare`` then compiles nothing more (the session compiled every part), nor
    does a second session."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"))

    def run(*args):
        res = subprocess.run([sys.executable, *args], capture_output=True, text=True, env=env, timeout=900)
        assert res.returncode == 0, res.stderr
        notices = [m.groups() for m in map(NOTICE.fullmatch, res.stderr.splitlines()) if m]
        assert all(where.startswith(str(tmp_path / "cache")) for _, _, where in notices), notices
        return res.stdout, [(part, _seconds(seconds)) for part, seconds, _ in notices]

    # (the control step compiles in the search's child process: loaded here, without a notice)
    session = [(part, seconds) for part, seconds, _ in PARTS if part != compiled_step.COMPILING]
    out, notices = run("-c", SESSION)
    assert out.strip() == "done" and notices == session
    out, notices = run("-m", "hybridmpc.cli", "prepare")
    assert notices == [] and "(0 of 3 parts compiled;" in out
    assert run("-c", SESSION) == ("done\n", [])


# ------------------------------------------------------------------------------------------------
# first compilation of 'bnb'
# ------------------------------------------------------------------------------------------------
def test_first_compilation_notice_fires_once_and_only_for_a_compilation():
    from numba import njit

    from hybridmpc._compile import watch_compilation

    calls = []

    @njit(cache=False)
    def twice(x):
        return x + 1

    with watch_compilation(lambda: calls.append(1)):
        twice(1)
        twice(1.5)  # a second compilation: no second notice
    assert calls == [1]
    with watch_compilation(lambda: calls.append(2)):
        twice(2)  # already compiled: no notice
    assert calls == [1]


def test_durations_are_quoted_as_the_range_measured():
    assert _compile.about((9.6, 20.4)) == "10-20 s" and _compile.about((7, 7.2)) == "7 s"
    assert all(low < high for _, (low, high), _ in PARTS)


def test_first_compilation_notice_text(caplog, monkeypatch):
    from hybridmpc import _compile
    from hybridmpc.methods.bnb import kernel

    monkeypatch.setattr(_compile, "_ANNOUNCED", set())  # once per process: this one may have announced already
    with caplog.at_level(logging.WARNING, logger="hybridmpc.methods.bnb"):
        for _ in range(2):  # the second call is silent
            _compile.announce(kernel.COMPILING, kernel.COMPILE_SECONDS, kernel.cache_dir, "hybridmpc.methods.bnb")
    (record,) = caplog.records
    assert re.fullmatch(r"hybridmpc: compiling the branch and bound's search and, in the background, its control "
                        r"step \(about 10-23 s on 2 idle "
                        r"cores, once; cached in .+; `hybridmpc prepare` compiles every compiled method ahead\)",
                        record.getMessage())


def _bnb_script() -> str:
    """Prints the engine, and the wall and CPU seconds of a first 'bnb' solve."""
    return ("import time, hybridmpc as hm; t, c = time.time(), time.process_time(); "
            "s = hm.examples.seron2005(5).solve([0, 1, 1], 0, method='bnb'); "
            "print(s.extra['engine'], round(time.time() - t, 1), round(time.process_time() - c, 1))")


def test_a_cached_compilation_loads_without_a_notice():
    hm.examples.seron2005(3).solve([0.0, 1.0, 1.0], 0.0, method="bnb")  # compiles or loads it into the cache here
    res = subprocess.run([sys.executable, "-c", _bnb_script()], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert "compiling" not in res.stderr and res.stdout.startswith("compiled")


def test_a_numba_cache_from_other_sources_is_purged(tmp_path):
    """numba does not invalidate a cached caller when a callee in another file changes:
    ``purge_stale_cache`` drops the cache files when the stamped sources differ (or are unknown)."""
    from types import SimpleNamespace

    from hybridmpc._compile import STAMP_NAME, purge_stale_cache

    pkg = tmp_path / "hybridmpc" / "methods" / "pkg"
    pkg.mkdir(parents=True)
    (tmp_path / "hybridmpc" / "status.py").write_text("OPTIMAL = 0\n")
    (pkg / "kernel.py").write_text("def f(): pass\n")
    (pkg / "step.py").write_text("def g(): pass\n")
    cache = tmp_path / "cache"
    cache.mkdir()
    dispatcher = SimpleNamespace(_cache=SimpleNamespace(_cache_path=str(cache)))

    def files():
        return sorted(p.name for p in cache.iterdir() if p.suffix in (".nbi", ".nbc"))

    for name in ("step.g-1.py311.nbi", "step.g-1.py311.1.nbc"):
        (cache / name).write_text("x")
    assert purge_stale_cache(dispatcher, pkg / "kernel.py") and files() == []  # no stamp: unknown
    assert (cache / STAMP_NAME).exists()
    (cache / "step.g-1.py311.nbi").write_text("x")
    assert not purge_stale_cache(dispatcher, pkg / "kernel.py") and files() == ["step.g-1.py311.nbi"]
    (pkg / "kernel.py").write_text("def f(): return 1\n")  # a callee changed, the caller did not
    assert purge_stale_cache(dispatcher, pkg / "kernel.py") and files() == []
    (cache / "step.g-1.py311.nbi").write_text("x")
    (tmp_path / "hybridmpc" / "status.py").write_text("OPTIMAL = 1\n")
    assert purge_stale_cache(dispatcher, pkg / "kernel.py") and files() == []
    # the library's own kernels stamp their cache directories when imported
    from hybridmpc.methods.bnb import kernel

    assert (Path(kernel.cache_dir()) / STAMP_NAME).exists()


def test_parts_compiled_aside_run_in_a_child_that_reports_each(tmp_path):
    """``compile_aside`` runs its parts in order in one child (a second start for any of them is
    refused); ``await_aside`` waits for one part only, ``aside_pending`` asks without waiting; a
    child that fails ends the wait for the parts it did not reach (the caller compiles them)."""
    from hybridmpc import _compile

    first, gate, second = tmp_path / "first", tmp_path / "gate", tmp_path / "second"
    wait_for_gate = f"import os, time\nwhile not os.path.exists({str(gate)!r}): time.sleep(0.01)"
    assert _compile.compile_aside((("part 1", f"open({str(first)!r}, 'w').write('1')"),
                                   ("part 2", f"{wait_for_gate}\nopen({str(second)!r}, 'w').write('2')")))
    assert not _compile.compile_aside((("part 2", "pass"),))  # one child per part
    _compile.await_aside("part 1")
    assert first.read_text() == "1"
    assert _compile.aside_pending("part 2") and not second.exists()  # (waits for the gate)
    gate.write_text("")
    _compile.await_aside("part 2")
    assert second.read_text() == "2" and not _compile.aside_pending("part 2")
    _compile.await_aside("part 2")  # nothing to wait for: returns
    assert _compile.compile_aside((("failing part", "raise SystemExit(3)"), ("never reached", "pass")))
    _compile.await_aside("never reached")  # no error: the caller compiles what the cache lacks
    assert not _compile.aside_pending("failing part")


def test_a_function_called_through_its_address_is_typed_as_it_returns():
    """:func:`hybridmpc._compile.function_at` calls a compiled function by the address
    :func:`~hybridmpc._compile.entry_point` gives, which checks the return type it is typed with."""
    from numba import njit, types as nbt

    from hybridmpc import _compile

    @njit
    def twice(x):
        return 2.0 * x

    typed = _compile.function_type(nbt.float64, 1.0)
    at = _compile.function_at(typed)

    @njit
    def call(address, x):
        return at(address)(x)

    assert call(_compile.entry_point(twice, typed), 3.0) == 6.0
    with pytest.raises(TypeError, match="returns float64, its address is typed as returning int64"):
        _compile.entry_point(twice, _compile.function_type(nbt.int64, 1.0))
