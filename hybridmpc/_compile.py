"""Base layer: what the compiled parts share -- the first-compilation notice, the fastmath flags, the cache stamp.

Imported only by the numba modules (:mod:`hybridmpc.backends.activeset`,
:mod:`hybridmpc.methods.bnb.kernel`, :mod:`hybridmpc.methods.svd.kernel`, ...), so it loads
numba only when a compiled part runs.

Every compilation a session can meet is announced by one mechanism, :func:`compiling`: a
WARNING record (printed on stderr unless the application configures logging) just before numba
starts compiling, once per process and part, quoting the part's measured durations (the fastest
and the slowest development machine, :func:`about`) and where numba caches it. The parts and
their constants: the branch and bound's search
(:data:`hybridmpc.methods.bnb.kernel.COMPILE_SECONDS`), its compiled control step
(:data:`hybridmpc.methods.bnb.compiled_step.COMPILE_SECONDS`) and the SVD construction
(:data:`hybridmpc.methods.svd.kernel.COMPILE_SECONDS`); ``hybridmpc prepare`` compiles all of them ahead
(:func:`hybridmpc.methods.compile_ahead`).
"""

from __future__ import annotations

import hashlib
import logging
import subprocess
import sys
import threading
from collections.abc import Callable, Sequence
from pathlib import Path

from numba import typeof, types as nbt
from numba.core import cgutils, event
from numba.extending import intrinsic

__all__ = ["watch_compilation", "compiling", "announce", "compile_aside", "await_aside", "aside_pending",
           "ASIDE_TIMEOUT", "FASTMATH", "purge_stale_cache", "STAMP_NAME", "function_type", "function_at",
           "entry_point"]

#: The file beside numba's cache files that records which sources they were compiled from.
STAMP_NAME = "hybridmpc-sources.sha256"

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


#: The parts announced in this process (:func:`announce`).
_ANNOUNCED: set[str] = set()


#: A measured duration as the notices quote it: (seconds on the fastest, on the slowest of the 2-core
#: development machines measured). The machines lent to the project have differed by 2x in
#: compilation speed (the same first 'bnb' use took a median of 19.0 s on one and 11.4 s on another).
Seconds = tuple[float, float]


def about(seconds: Seconds) -> str:
    """``seconds`` as the notices quote it: ``"10-23 s"``."""
    low, high = round(seconds[0]), round(seconds[1])
    return f"{low} s" if low == high else f"{low}-{high} s"


def announce(what: str, seconds: Seconds, where: Callable[[], str] | str, logger: str = "hybridmpc.methods") -> bool:
    """Log the notice that ``what`` is being compiled, unless this process announced it already.

    Parameters
    ----------
    what : str
        The part, as the notice names it (e.g. "the branch and bound's search"); a part is
        announced once per process.
    seconds : Seconds
        Its measured duration from an empty cache on the development machines (fastest, slowest).
    where : callable or str
        numba's cache directory of the part (a callable is called only when the notice is logged).
    logger : str
        The logger of the record (a WARNING).

    Returns
    -------
    bool
        Whether the notice was logged.
    """
    if what in _ANNOUNCED:
        return False
    _ANNOUNCED.add(what)
    logging.getLogger(logger).warning(
        "hybridmpc: compiling %s (about %s on 2 idle cores, once; cached in %s; `hybridmpc prepare` "
        "compiles every compiled method ahead)",
        what, about(seconds), where() if callable(where) else where)
    return True


def compiling(what: str, seconds: Seconds, where: Callable[[], str] | str, logger: str = "hybridmpc.methods"):
    """A context manager under which numba's first compilation is announced (:func:`announce`).

    Nothing is logged when everything under it is loaded from numba's on-disk cache or was
    compiled earlier in the process, nor when ``what`` was announced before.
    """
    return watch_compilation(lambda: announce(what, seconds, where, logger))


#: The line a child process of :func:`compile_aside` prints when it has compiled a part.
_DONE = "hybridmpc: compiled aside: "
#: Seconds :func:`await_aside` waits for a part before the caller compiles it itself.
ASIDE_TIMEOUT = 600.0


class _Child:
    """A child process compiling parts in order, and the parts it has reported done."""

    def __init__(self, parts: Sequence[tuple[str, str]]) -> None:
        code = "\n".join(f"exec({stmt!r})\nprint({_DONE + part!r}, flush=True)" for part, stmt in parts)
        self.proc = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                     stderr=subprocess.DEVNULL, text=True)
        self.done = {part: threading.Event() for part, _ in parts}
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            event_ = self.done.get(line.rstrip("\n").removeprefix(_DONE))
            if event_ is not None and line.startswith(_DONE):
                event_.set()
        self.proc.wait()  # (ended: a part it did not report is the caller's to compile)
        for event_ in self.done.values():
            event_.set()


#: The child processes of :func:`compile_aside`, by part.
_ASIDE: dict[str, _Child] = {}


def compile_aside(parts: Sequence[tuple[str, str]]) -> bool:
    """Start compiling ``parts`` in a child process while this one compiles something else.

    numba compiles in one thread per process; two parts that do not call each other (the
    branch and bound's search and the callees it calls through their addresses) compile on two
    cores at once when a child process compiles one into numba's on-disk cache, shared through
    the environment (``NUMBA_CACHE_DIR``), and this process then loads it (:func:`await_aside`
    first). The child reports each part as it finishes, so a caller waits only for the parts it
    needs (:func:`aside_pending` asks without waiting). A child that fails costs nothing but its
    time: this process compiles what the cache lacks.

    Parameters
    ----------
    parts : sequence of (str, str)
        Each part's name (one child per part and process) and the Python code that compiles it,
        run in this order in one ``python -c`` process with this interpreter and environment; its
        output is discarded.

    Returns
    -------
    bool
        Whether a child was started (not when one was started for any of the parts before).
    """
    if any(part in _ASIDE for part, _ in parts) or not sys.executable:
        return False
    try:
        child = _Child(parts)
    except OSError:  # pragma: no cover - no interpreter to run (e.g. an embedded Python)
        return False
    _ASIDE.update((part, child) for part, _ in parts)
    return True


def await_aside(part: str) -> None:
    """Wait until the child process compiling ``part`` (:func:`compile_aside`), if one was started,
    has compiled it or ended; after :data:`ASIDE_TIMEOUT` seconds it is stopped (the caller
    compiles what the cache lacks)."""
    child = _ASIDE.pop(part, None)
    if child is not None and not child.done[part].wait(ASIDE_TIMEOUT):  # pragma: no cover - stuck for 10 minutes
        child.proc.kill()


def aside_pending(part: str) -> bool:
    """Whether a child process is still compiling ``part`` (:func:`compile_aside`; no wait)."""
    child = _ASIDE.get(part)
    return child is not None and not child.done[part].is_set()


def function_type(restype, *examples) -> nbt.FunctionType:
    """The numba type of a compiled function that takes arguments of the types of ``examples``
    (``typeof`` of each: a Python int is an int64) and returns ``restype``."""
    return nbt.FunctionType(restype(*(typeof(a) for a in examples)))


def function_at(fn_type: nbt.FunctionType):
    """An intrinsic ``at(address)``: in compiled code, the compiled function of type ``fn_type`` at
    ``address`` (:func:`entry_point`), called by numba's own calling convention.

    numba compiles a jitted callee into each caller's code: the callee's optimised module is
    linked into the caller's and optimised and emitted again with it, at every level of a call
    chain. A call through an address links nothing, so the caller compiles without the callee
    (e.g. in another process, :func:`compile_aside`) and neither is compiled twice.
    """
    @intrinsic
    def at(typingctx, address):
        def codegen(context, builder, signature, args):
            fn = cgutils.create_struct_proxy(fn_type)(context, builder)
            fn.jit_addr = builder.inttoptr(args[0], context.get_value_type(nbt.voidptr))
            return fn._getvalue()
        return fn_type(nbt.int64), codegen
    return at


def entry_point(dispatcher, fn_type: nbt.FunctionType) -> int:
    """The address of ``dispatcher``'s compiled overload for the arguments of ``fn_type`` (compiled
    or loaded first), numba's own entry point, for :func:`function_at`; its return type is checked
    against ``fn_type``'s (a ``TypeError`` names both)."""
    sig = fn_type.signature
    cres = dispatcher.overloads.get(sig.args)
    if cres is None:
        dispatcher.compile(sig.args)
        cres = dispatcher.overloads[sig.args]
    if cres.signature.return_type != sig.return_type:
        raise TypeError(f"{dispatcher.py_func.__qualname__} returns {cres.signature.return_type}, "
                        f"its address is typed as returning {sig.return_type}")
    return cres.library.get_pointer_to_function(cres.fndesc.llvm_func_name)


def purge_stale_cache(dispatcher, module_file: str | Path, also: tuple[str | Path, ...] = ()) -> bool:
    """Delete numba's cache files of a compiled method unless they were written from its current sources.

    numba invalidates a cached function when *its own* file changes, not when a function it
    calls from another file does: after ``kernel.py`` changed, the cached compiled step of
    ``compiled_step.py`` would still run the old kernel. So a hash of the sources the compiled functions
    of ``module_file``'s directory depend on -- that directory's ``.py`` files, those of the
    directories ``also`` (e.g. :mod:`hybridmpc.backends`, whose solver the search compiles in),
    this module (the fastmath flags) and the package's ``status.py`` (the status codes) -- is kept in
    :data:`STAMP_NAME` in the directory where numba caches ``dispatcher`` (a function of that
    directory); when it differs, or cache files exist without it, the ``.nbi``/``.nbc`` files
    there are deleted and the next call compiles. Called when the module is imported, before
    any of its functions runs. Returns whether a file was deleted; file-system errors (and a
    numba without these internals) leave the cache as it is.
    """
    try:
        cache = Path(dispatcher._cache._cache_path)
    except AttributeError:  # pragma: no cover - another numba's internals
        return False
    here = Path(module_file).resolve().parent
    package = next(d for d in (here, *here.parents) if d.name == "hybridmpc")  # the innermost
    digest = hashlib.sha256()
    sources = [f for d in (here, *(Path(a).resolve() for a in also)) for f in sorted(d.glob("*.py"))]
    for f in sources + [Path(__file__).resolve(), package / "status.py"]:
        digest.update(f.name.encode())
        digest.update(f.read_bytes())
    want = digest.hexdigest()
    stamp = cache / STAMP_NAME
    try:
        have = stamp.read_text().strip()
    except OSError:
        have = None
    if have == want:
        return False
    removed = False
    for f in list(cache.glob("*.nbi")) + list(cache.glob("*.nbc")):
        try:
            f.unlink()
            removed = True
        except OSError:
            pass
    try:
        cache.mkdir(parents=True, exist_ok=True)
        stamp.write_text(want + "\n")
    except OSError:
        pass
    return removed
