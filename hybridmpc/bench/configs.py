"""Bench layer: method configurations -- which methods and solvers a run compares, from ``--methods``.

A :class:`MethodConfig` is a method of :data:`hybridmpc.methods.REGISTRY` (or the closed-loop
``linear`` baseline) with one solver and, for a method with a variant option
(:attr:`hybridmpc.methods.Method.variant_option`), its variant: 'miqp' its MLD formulation,
'svd' its interior-point rule. :func:`available_methods` discovers what is installed;
:func:`parse_methods` reads ``--methods`` tokens and checks every solver name up front.
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable
from dataclasses import dataclass, replace

from .. import examples
from ..errors import HybridMPCError, ModelError

__all__ = ["MethodConfig", "SOLVER_SWEEP", "available_methods", "parse_methods", "check_solver", "pip_hint"]


@dataclass(frozen=True)
class MethodConfig:
    """A method of :data:`hybridmpc.methods.REGISTRY` (or the ``linear`` baseline) with one solver.

    Attributes
    ----------
    method : the method name.
    solver : the solver label written in the CSV (the backend the method reports using).
    solver_arg : what is passed as ``solver=`` (None: the method's default).
    formulation : the MLD formulation of 'miqp' (:data:`hybridmpc.mld.FORMULATIONS`), passed as
        ``formulation=``; '' for every other method.
    """

    method: str
    solver: str
    solver_arg: str | None = None
    formulation: str = ""

    @property
    def label(self) -> str:
        """``method/solver`` (``method/solver:formulation`` when there is one)."""
        return f"{self.method}/{self.solver}" + (f":{self.formulation}" if self.formulation else "")


#: The solver labels :func:`_probe_solver` found, by ``(method, solver)``: successes only.
_PROBED: dict[tuple[str, str | None], str] = {}


def _probe_solver(method: str, solver: str | None) -> str:
    """The solver a method reports using, from one tiny solve (N = 2, the paper's state).

    A probe that fails gives ``solver`` (or 'default') for this call only: it is not remembered,
    so a transient failure (a solver patched in a test, an interrupted compile) does not relabel
    every later row of the process.
    """
    key = (method, solver)
    if key not in _PROBED:
        p = examples.seron2005(2)
        try:
            sol = p.solve(examples.SERON2005_X0, examples.SERON2005_U_PREV, method=method, solver=solver)
        except HybridMPCError:
            return solver or "default"
        _PROBED[key] = str(sol.solver)
    return _PROBED[key]


#: Methods benchmarked by default with each backend of their record (:attr:`hybridmpc.methods.Method.solvers`,
#: the first only in a quick run); the others run with their default backend.
SOLVER_SWEEP = ("enumerate",)


def available_methods(quick: bool = False) -> list[MethodConfig]:
    """Every method of :data:`hybridmpc.methods.REGISTRY` with each solver worth comparing.

    The methods of :data:`SOLVER_SWEEP` with every solver of their record ('enumerate': Clarabel
    and DAQP; the first only when ``quick``), 'miqp' with every installed MIQP solver in its
    default formulation (:func:`hybridmpc.methods.miqp.default_formulation`), every other method
    with its default solver (discovered at run time).
    """
    from ..methods import REGISTRY
    from ..methods.miqp import default_formulation, installed_miqp_solvers

    out: list[MethodConfig] = []
    for name, record in REGISTRY.items():
        if name in SOLVER_SWEEP and record.solvers:
            for s in record.solvers[:1] if quick else record.solvers:
                out.append(MethodConfig(name, s, s))
        elif name == "miqp":
            out += [MethodConfig(name, s, s, default_formulation(s)) for s in installed_miqp_solvers()]
        else:
            # the variant of the default (svd: its interior rule) in the row, as for miqp
            variant = record.options[record.variant_option] if record.variant_option else ""
            out.append(MethodConfig(name, _probe_solver(name, None), None, variant or ""))
    return out


def _variants(method: str) -> tuple[str, ...] | None:
    """The values of the method's variant option (:attr:`Method.variant_option`), None without one."""
    from ..methods import REGISTRY

    option = REGISTRY[method].variant_option
    if option == "formulation":
        from ..mld import FORMULATIONS

        return tuple(FORMULATIONS)
    if option == "interior":
        from ..methods.svd import INTERIOR_RULES

        return tuple(INTERIOR_RULES)
    return None


def parse_methods(tokens: Iterable[str] | None, quick: bool = False) -> tuple[list[MethodConfig], bool]:
    """Method configurations from ``--methods`` tokens: ``name``, ``name:solver``, ``miqp:solver:formulation``
    or ``svd:solver:interior``.

    ``miqp:SCIP:hull`` is SCIP on the convex-hull formulation, ``miqp::hull`` every installed
    MIQP solver on it; ``miqp`` and ``miqp:SCIP`` use the solver's default formulation.

    Returns
    -------
    (configs, include_linear)
        ``include_linear``: whether the closed-loop ``linear`` baseline is wanted (always when
        ``tokens`` is None).

    Raises
    ------
    ModelError
        For an unknown method name, a third field given to a method without a variant option
        (:attr:`hybridmpc.methods.Method.variant_option`: miqp's formulation, svd's interior
        rule, e.g. ``svd::tightened``), or an unknown value of it.
    """
    from ..methods import METHODS, REGISTRY
    from ..methods.miqp import default_formulation

    if tokens is None:
        return available_methods(quick), True
    defaults: list[MethodConfig] = []  # discovered only when a token names no solver (it probes solves)
    out: list[MethodConfig] = []
    linear = False
    for tok in tokens:
        name, _, rest = str(tok).partition(":")
        solver, _, form = rest.partition(":")
        if name == "linear":
            linear = True
            continue
        if name not in METHODS:
            close = difflib.get_close_matches(name, list(METHODS) + ["linear"], n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ModelError(f"methods: unknown method {name!r}{hint}; available: {sorted(METHODS) + ['linear']} "
                             f"(optionally name:solver, e.g. enumerate:daqp, miqp:GUROBI, and "
                             f"miqp:solver:formulation, e.g. miqp:SCIP:hull)")
        if form:
            variants = _variants(name)
            if variants is None:
                raise ModelError(f"methods: {tok!r}: only miqp (miqp:solver:formulation) and svd "
                                 f"(svd:solver:interior) take a third field")
            if form not in variants:
                raise ModelError(f"methods: {tok!r}: unknown {REGISTRY[name].variant_option} {form!r}; expected "
                                 f"one of {sorted(variants)}")
        if solver:
            check_solver(name, solver, tok)
            label = solver.upper() if name == "miqp" else solver
            variant = (form or default_formulation(label)) if name == "miqp" else \
                (form or REGISTRY[name].options["interior"]) if name == "svd" else ""
            cfg = MethodConfig(name, label if name in ("miqp", "enumerate") else _probe_solver(name, solver),
                               label, variant)
            out.append(cfg)
        else:
            defaults = defaults or available_methods(quick)
            out += [replace(c, formulation=form) if form else c for c in defaults if c.method == name]
    seen: dict[MethodConfig, None] = {}
    for c in out:
        seen.setdefault(c, None)
    return list(seen), linear


def pip_hint(package: str) -> str:
    """How to install ``package``: the extra of hybridmpc that requires it, if there is one."""
    from importlib import metadata

    try:
        requirements = metadata.requires("hybridmpc") or []
    except metadata.PackageNotFoundError:  # pragma: no cover - not installed
        requirements = []
    for req in requirements:
        spec, _, marker = req.partition(";")
        if "extra" in marker and spec.strip().split("[")[0].split(">")[0].split("=")[0].strip() == package:
            extra = marker.split("==")[-1].strip().strip("'\"")
            return f"`pip install 'hybridmpc[{extra}]'` (or `pip install {package}`)"
    return f"`pip install {package}`"


def check_solver(method: str, solver: str, token: str | None = None) -> None:
    """A :class:`ModelError` unless ``method`` takes ``solver`` here and now: 'miqp' one of the
    installed MIQP solvers (the pip command that brings a missing one), the other methods one of
    the backends of their record (:attr:`hybridmpc.methods.Method.solvers`), with a suggestion."""
    import difflib

    from ..methods import REGISTRY

    where = f"methods: {token or f'{method}:{solver}'!r}"
    if method == "miqp":
        from ..methods.miqp import MIQP_SOLVERS, installed_miqp_solvers

        label, installed = solver.upper(), installed_miqp_solvers()
        if label not in MIQP_SOLVERS:
            close = difflib.get_close_matches(label, list(MIQP_SOLVERS), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ModelError(f"{where}: unknown MIQP solver {solver!r}{hint}; installed: {installed}, known: "
                             f"{sorted(MIQP_SOLVERS)}")
        if label not in installed:
            raise ModelError(f"{where}: {label} is not installed (installed MIQP solvers: {installed}); "
                             f"{pip_hint(MIQP_SOLVERS[label][1])} provides it")
        return
    choices = REGISTRY[method].solvers
    if choices and solver not in choices:
        close = difflib.get_close_matches(solver, list(choices), n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ModelError(f"{where}: unknown solver {solver!r} of method {method!r}{hint}; expected one of "
                         f"{list(choices)}")

