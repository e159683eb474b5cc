"""Write the API reference's pages (``docs/api/``) from the package itself.

Every public module of ``hybridmpc`` (no part of its dotted name starts with ``_``) gets a page:
its docstring, then a table of every name in its ``__all__`` with the first sentence of its
docstring, each name linking to a page of its own (``docs/api/generated/<module>.<name>.rst``). A
module re-exports names defined elsewhere (for instance ``hybridmpc.Solution``, defined in
:mod:`hybridmpc.solution`): each such name still gets its own page, under the name the module
exports it by. Submodules named in a package's ``__all__`` (such as ``hybridmpc.examples``) link
to their own module page. Walking the package at build time keeps the reference complete when
modules move; pages are rewritten only when their text changes (Sphinx then rebuilds only those).
"""

from __future__ import annotations

import importlib
import inspect
import pkgutil
import re
from pathlib import Path

PACKAGE = "hybridmpc"


def public_modules(package: str = PACKAGE) -> list[str]:
    """The importable public modules of ``package``, the package itself first."""
    root = importlib.import_module(package)
    names = [package]
    for info in pkgutil.walk_packages(root.__path__, package + "."):
        if any(part.startswith("_") for part in info.name.split(".")[1:]):
            continue
        names.append(info.name)
    return sorted(names, key=lambda n: (n.count(".") > 0, n))


def summary(obj: object) -> str:
    """The first sentence of ``obj``'s own docstring (data: '' unless it is a module-level docstring).

    The first paragraph, cut at the first '. ' outside an inline literal.
    """
    doc = inspect.getdoc(obj) if (inspect.isclass(obj) or callable(obj) or inspect.ismodule(obj)) else None
    if not doc:
        return ""
    para = " ".join(line.strip() for line in doc.split("\n\n", 1)[0].splitlines())
    for match in re.finditer(r"\.(\s|$)", para):
        head = para[: match.start() + 1]
        if head.endswith(("e.g.", "i.e.", "cf.", "vs.")):
            continue
        if head.count("``") % 2 == 0 and head.count("(") == head.count(")"):
            return head
    return para if para.count("``") % 2 == 0 else ""


def _escaped(text: str) -> str:
    from pyresolve import escape_bars

    lines = [text]
    escape_bars(None, None, None, None, None, lines)
    return lines[0]


def _directive(obj: object) -> str:
    if inspect.isclass(obj):
        return "autoclass"
    if inspect.isroutine(obj) or hasattr(obj, "py_func"):  # functions, numba dispatchers
        return "autofunction"
    return "autodata"


def _home(obj: object) -> str | None:
    """The public module that defines ``obj`` and exports it in its ``__all__`` (it has the page)."""
    home = getattr(obj, "__module__", None) if (inspect.isclass(obj) or inspect.isroutine(obj)) else None
    if not home or any(part.startswith("_") for part in home.split(".")[1:]):
        return None
    module = importlib.import_module(home)
    name = getattr(obj, "__name__", None)
    return home if name in getattr(module, "__all__", ()) and getattr(module, name, None) is obj else None


def _object_page(module: str, name: str, obj: object) -> str:
    title = f"{module}.{name}"
    home = _home(obj)
    lines = [title, "=" * len(title), ""]
    if home and home != module:
        lines += [f"Defined in :mod:`{home}` (:obj:`{home}.{obj.__name__}`), exported here.", ""]
    lines += [f".. currentmodule:: {module}", "", f".. {_directive(obj)}:: {name}"]
    if inspect.isclass(obj):
        lines.append("   :members:")
    if home and home != module:
        lines.append("   :no-index:")  # the defining module's page is the target of references
    return "\n".join(lines).rstrip() + "\n"


def _module_page(name: str, modules: list[str], pages: dict[str, str]) -> str:
    module = importlib.import_module(name)
    exported = list(getattr(module, "__all__", []))
    title = f"``{name}``"
    lines = [title, "=" * len(title), "", f".. automodule:: {name}", "   :no-members:", "",
             f".. currentmodule:: {name}", ""]
    submodules = [n for n in exported if inspect.ismodule(getattr(module, n, None))]
    objects = [n for n in exported if n not in submodules]
    if objects:
        lines += [".. list-table::", "   :widths: 30 70", "   :class: api-names", ""]
        for n in objects:
            obj = getattr(module, n)
            page = f"generated/{name}.{n}"
            pages[page] = _object_page(name, n, obj)
            text = _escaped(summary(obj))
            lines += [f"   * - :doc:`{n} <{page}>`", f"     - {text}" if text else "     -"]
        lines += ["", ".. toctree::", "   :hidden:", ""] + [f"   generated/{name}.{n}" for n in objects] + [""]
    children = [m for m in modules if m.rsplit(".", 1)[0] == name and m != name]
    linked = sorted(set(children) | {getattr(module, n).__name__ for n in submodules})
    if linked:
        lines += ["Submodules", "----------", ""] + [f"* :mod:`{m}`" for m in linked] + [""]
    if not exported:
        lines += [f"``{name}`` declares no ``__all__``: it has no public names of its own.", ""]
    return "\n".join(lines)


def write_pages(out: Path) -> list[str]:
    """Write the module pages, the per-name pages and ``out/index.rst``; return the modules."""
    modules = public_modules()
    pages: dict[str, str] = {}
    for name in modules:
        pages[name] = _module_page(name, modules, pages)
    pages["index"] = "\n".join([
        "API reference",
        "=============",
        "",
        "Every public name of ``hybridmpc``: the names of ``hybridmpc.__all__`` (the package page) and",
        "of each public submodule's ``__all__``, one page each, generated from the docstrings at build",
        "time. Modules whose name starts with an underscore are internal and not listed.",
        "",
        ".. toctree::",
        "   :maxdepth: 1",
        "",
        *[f"   {m}" for m in modules],
        "",
    ])
    (out / "generated").mkdir(parents=True, exist_ok=True)
    wanted = {out / f"{page}.rst": text for page, text in pages.items()}
    for stale in list(out.glob("*.rst")) + list((out / "generated").glob("*.rst")):
        if stale not in wanted:
            stale.unlink()
    for path, text in wanted.items():
        if not path.exists() or path.read_text() != text:
            path.write_text(text)
    return modules
