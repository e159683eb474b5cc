"""Command line (top layer): ``hybridmpc reproduce --out DIR``, ``hybridmpc bench ...``, ``hybridmpc prepare``.

Parsing the arguments loads no solver package; each subcommand imports what it runs. Every
argument is checked before any work or output; a bad one ends the command with one line on
stderr and exit code 2 (130 when interrupted).
"""

from __future__ import annotations

import argparse
import sys

__all__ = ["main"]


def _reproduce_parser(sub) -> None:
    p = sub.add_parser("reproduce", help="reproduce the paper's Section 4 (Figs 3-7) into DIR")
    p.add_argument("--out", required=True, help="output directory (created if missing)")
    p.add_argument("--horizon", type=int, default=5, help="horizon N (default 5)")
    p.add_argument("--steps", type=int, default=40, help="closed-loop steps (default 40)")
    p.add_argument("--x0", type=float, nargs="+", default=None,
                   help="initial state z0 xi0_1 ... xi0_n (default 0 1 1): z0 = v_{-1}, the backlash output "
                        "before the first step, and xi0 the plant state")
    p.add_argument("--u-prev", type=float, default=None, help="u_{-1} (default 0)")
    p.add_argument("--controllers", nargs="+", default=None,
                   help="subset of controllers to run (default: all)")


def _run_reproduce(args, argv) -> int:
    from .reproduce import reproduce

    result = reproduce(args.out, horizon=args.horizon, steps=args.steps, x0=args.x0,
                       u_prev=args.u_prev, controllers=args.controllers, progress=True)
    print(result.summary.to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    print(f"\nwrote {', '.join(str(p) for p in result.files)}")
    return 0


#: Seconds of ``hybridmpc prepare`` from an empty numba cache on the 2-core development machines
#: when idle (fastest, slowest, as :data:`hybridmpc._compile.Seconds`; not imported here: it
#: loads numba): the search, then the SVD construction, while the search's child process
#: compiles the control step, which is then loaded. Measured: 18.2 s (2026-12-24; 9.0 s the
#: search, 9.1 s the SVD part) and 43.5 s on a slower machine (the SVD construction 19.5 s of it;
#: 48.9 s before the step was moved after the SVD part).
PREPARE_SECONDS = (18, 44)
_PREPARE_ABOUT = f"{PREPARE_SECONDS[0]}-{PREPARE_SECONDS[1]} s"


def _prepare_parser(sub) -> None:
    sub.add_parser("prepare", help=f"compile every compiled method ahead (numba, about {_PREPARE_ABOUT} once; "
                                   f"cached for later processes)",
                   description=f"Compile now what a first session compiles -- method 'bnb' (its search and "
                               f"its compiled control step) and method 'svd' (its construction) -- about "
                               f"{_PREPARE_ABOUT} from an empty cache on 2 idle cores (longer on a busy "
                               f"machine: 95-143 s measured at load 3-6), once, so that the first solve or "
                               f"controller of a later process does not wait for it. Run it after installing or "
                               f"updating the package, or after changing NUMBA_CACHE_DIR. The cache is numba's: "
                               f"NUMBA_CACHE_DIR, else __pycache__ next to the package's sources. On a warm cache "
                               f"it takes about a second.")


def _run_prepare(args, argv) -> int:
    import time

    from .methods import compile_ahead

    def report(part) -> None:
        how = "compiled" if part.compiled else "loaded from the cache"
        print(f"  {part.part}: {how} in {part.seconds:.1f} s", flush=True)

    t0 = time.perf_counter()
    print("hybridmpc prepare: compiling (or loading from numba's cache) what a first session compiles", flush=True)
    parts = compile_ahead(progress=report)
    where = ", ".join(dict.fromkeys(p.cache_dir for p in parts))
    print(f"hybridmpc prepare: ready in {time.perf_counter() - t0:.1f} s ({sum(p.compiled for p in parts)} of "
          f"{len(parts)} parts compiled; cached in {where})")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``hybridmpc`` command."""
    from . import __version__

    argv = list(sys.argv[1:] if argv is None else argv)
    parser = argparse.ArgumentParser(
        prog="hybridmpc", description="Hybrid MPC of the backlash example (Seron, Yoo & Goodwin 2005): reproduce "
                                      "the paper's Section 4, benchmark the methods, compile the compiled methods "
                                      "ahead. `hybridmpc COMMAND --help` for each.")
    parser.add_argument("--version", action="version", version=f"hybridmpc {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    _reproduce_parser(sub)
    from .bench.cli import add_parser, run

    add_parser(sub)
    _prepare_parser(sub)
    handlers = {"reproduce": _run_reproduce, "bench": run, "prepare": _run_prepare}
    args = parser.parse_args(argv)
    from .errors import HybridMPCError

    try:
        return handlers[args.command](args, argv)
    except HybridMPCError as exc:
        print(f"hybridmpc {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # e.g. the disk filled up while writing: one line, not a traceback
        print(f"hybridmpc {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"\nhybridmpc {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
