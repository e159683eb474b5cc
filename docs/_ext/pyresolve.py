"""Resolve the docstrings' Python cross-references the way a reader of the source resolves them.

The docstrings name objects as their own module sees them: ``:class:`ModelError``` in
:mod:`hybridmpc.problem`, which imports it, ``:meth:`HorizonProblem.solve``` in a module that
imports the class, ``:func:`._common.finish``` relative to the package. Sphinx's Python domain looks
a name up only among the documented names under the current module. This post-transform runs before
Sphinx's own resolution: for each Python reference that does not name a documented object exactly,
it looks the name up in the Python namespace of the module (and class) the reference was written
in, then in its packages, and

* points the reference at the documented page of that object (the name it is defined by when that
  one is documented, otherwise the documented alias closest to the reference's module);
* renders it as code without a link when the object exists but has no page (a private helper such
  as ``_common.finish``: the documentation covers the public names only);
* leaves it to Sphinx when no such object exists, so that a broken reference still fails a
  ``-W`` build.

The docstrings also write absolute values and norms as ``|x|`` in running text, which reST reads
as a substitution reference: :func:`escape_bars` escapes those bars (outside literals and roles)
before the docstring is parsed. No docstring of the package uses a substitution.
"""

from __future__ import annotations

import importlib
import inspect
import re
from typing import Any

from docutils import nodes
from sphinx.addnodes import pending_xref
from sphinx.transforms.post_transforms import SphinxPostTransform

_MISSING = object()
_FIELD = object()
_INDEX: dict[int, list[str]] = {}
_INDEXED: set[str] = set()


def _import(path: str) -> Any:
    """The object named by the dotted ``path`` (a module, or attributes of one), or _MISSING."""
    parts = path.split(".")
    for cut in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:cut]))
        except Exception:  # noqa: BLE001 - any import failure means "not this prefix"
            continue
        for attr in parts[cut:]:
            try:
                obj = inspect.getattr_static(obj, attr) if inspect.isclass(obj) else getattr(obj, attr)
            except AttributeError:
                if inspect.isclass(obj) and _instance_attribute(obj, attr):
                    return _FIELD  # set on instances (a field, or in __init__): exists, has no page
                return _MISSING
        return obj
    return _MISSING


def _instance_attribute(cls: type, attr: str) -> bool:
    """Whether instances of ``cls`` get ``attr``: a dataclass field or annotation, or ``self.attr =``."""
    for klass in inspect.getmro(cls):
        if attr in getattr(klass, "__dataclass_fields__", {}) or attr in vars(klass).get("__annotations__", {}):
            return True
        try:
            source = inspect.getsource(klass)
        except (OSError, TypeError):
            continue
        if re.search(rf"self\.{re.escape(attr)}\b(?![\w(.\[])[^=\n]*[^=!<>]=(?!=)", source):
            return True
    return False


def _key(obj: Any) -> int:
    return id(obj)


def _index(objects: dict) -> None:
    for name in objects:
        if name in _INDEXED:
            continue
        _INDEXED.add(name)
        obj = _import(name)
        if obj is not _MISSING:
            _INDEX.setdefault(_key(obj), []).append(name)


_BAR = re.compile(r"(?<![\\|])\|(?=[^\s|])([^|]*?[^\s|\\])\|(?!\|)")
_CODE = re.compile(r"(``.*?``|:\w+:`[^`]*`|`[^`]*`_?)")


def escape_bars(app, what, name, obj, options, lines: list[str]) -> None:
    """``|x|`` -> ``\\|x\\|`` in running text of a docstring (autodoc-process-docstring)."""
    in_literal = False
    for i, line in enumerate(lines):
        if "|" not in line:
            in_literal ^= line.count("``") % 2 == 1
            continue
        out, rest = [], line
        if in_literal:  # a literal opened on an earlier line
            end = rest.find("``")
            if end < 0:
                continue
            out.append(rest[: end + 2])
            rest = rest[end + 2:]
            in_literal = False
        for j, part in enumerate(_CODE.split(rest)):
            if j % 2 == 1:
                out.append(part)
                continue
            if part.count("``") % 2 == 1:  # a literal that goes on to the next line
                head, _, tail = part.partition("``")
                out.append(_BAR.sub(r"\\|\1\\|", head) + "``" + tail)
                in_literal = True
                continue
            out.append(_BAR.sub(r"\\|\1\\|", part))
        lines[i] = "".join(out)


def _scopes(module: str | None, klass: str | None, relative: bool) -> list[str]:
    scopes: list[str] = []
    if module:
        parts = module.split(".")
        if klass and not relative:
            scopes.append(f"{module}.{klass}")
        # the module itself, then its packages up to the root
        scopes += [".".join(parts[:i]) for i in range(len(parts), 0, -1)]
    return scopes


def _defined_in(page: str) -> tuple[str | None, str | None]:
    """The module (and class) that define the object a generated API page documents."""
    obj = _import(page)
    if obj is _MISSING:
        return None, None
    if inspect.isclass(obj):
        return obj.__module__, obj.__qualname__
    return getattr(obj, "__module__", None), None


def _lookup(target: str, module: str | None, klass: str | None, page: str = "") -> Any:
    """The object ``target`` names from inside ``module`` (and ``klass``), or _MISSING.

    ``page`` is the dotted name a generated API page documents (a re-exported name's page has the
    exporting module as its context, but its docstring was written in the defining module).
    """
    relative = target.startswith(".")
    target = target.lstrip(".")
    scopes = _scopes(module, klass, relative)
    if page:
        home, home_class = _defined_in(page)
        if klass and home:  # a method's docstring: the class's own module
            owner = _import(f"{module}.{klass}")
            if inspect.isclass(owner):
                home, home_class = owner.__module__, owner.__qualname__
        scopes += [s for s in _scopes(home, home_class, relative) if s not in scopes]
    scopes.append("")
    for scope in scopes:
        obj = _import(f"{scope}.{target}" if scope else target)
        if obj is not _MISSING:
            return obj
    return _MISSING


def _documented(obj: Any, target: str, module: str | None) -> str | None:
    names = _INDEX.get(_key(obj), [])
    last = target.rsplit(".", 1)[-1]
    if not (inspect.ismodule(obj) or inspect.isclass(obj) or callable(obj) or isinstance(obj, property)):
        names = [n for n in names if n.rsplit(".", 1)[-1] == last]  # data: the same name, not just the value
    if not names:
        return None
    canonical = None
    if inspect.ismodule(obj):
        canonical = obj.__name__
    elif hasattr(obj, "__module__") and hasattr(obj, "__qualname__"):
        canonical = f"{obj.__module__}.{obj.__qualname__}"
    if canonical in names:
        return canonical

    def closeness(name: str) -> tuple[int, int]:
        common = 0
        for a, b in zip(name.split("."), (module or "").split(".")):
            if a != b:
                break
            common += 1
        return (-common, len(name))

    return min(names, key=closeness)


class ResolveFromSource(SphinxPostTransform):
    default_priority = 5  # before sphinx's ReferencesResolver (10)

    def run(self, **kwargs: Any) -> None:
        domain = self.env.get_domain("py")
        objects = domain.objects
        modules = getattr(domain, "modules", {})
        _index(objects)
        _index(modules)
        for node in list(self.document.findall(pending_xref)):
            if node.get("refdomain") != "py":
                continue
            target = node.get("reftarget", "")
            if not target or target in objects or target in modules:
                continue
            module, klass = node.get("py:module"), node.get("py:class")
            # Sphinx's own lookup under the current module and class finds it: leave it alone
            if not target.startswith(".") and any(
                    f"{p}.{target}" in objects for p in filter(None, (f"{module}.{klass}" if klass else None, module))):
                continue
            source = self.document.get("source", "") or ""
            page = source.rsplit("/", 1)[-1][: -len(".rst")] if "/api/generated/" in source else ""
            obj = _lookup(target, module, klass, page)
            if obj is _MISSING:
                continue
            name = _documented(obj, target, module)
            if name is not None:
                node["reftarget"] = name
                node["refspecific"] = False
                continue
            # an existing object without a page (private): code, no link
            text = node.astext()
            node.replace_self(nodes.literal(text, text, classes=["xref", "py", "internal-name"]))


def setup(app):
    app.add_post_transform(ResolveFromSource)
    app.connect("autodoc-process-docstring", escape_bars)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
