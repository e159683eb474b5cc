"""Check the built site's internal links and images: ``python docs/check_links.py docs/_build/html``.

Every ``href`` and ``src`` of every page that is not an external address must name a file of the
build, and a ``#fragment`` must name an ``id`` of its page. External links (http, https, mailto)
are not checked: the build runs offline. Exit status 1 and one line per broken link when any is
broken.
"""

from __future__ import annotations

import os
import sys
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote, urlsplit


class _Page(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.ids: set[str] = set()
        self.links: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        values = dict(attrs)
        for key in ("id", "name"):
            if values.get(key):
                self.ids.add(values[key])
        for key in ("href", "src"):
            if values.get(key) and not (tag == "link" and values.get("rel") in ("preconnect", "dns-prefetch")):
                self.links.append(values[key])


def broken_links(root: Path) -> list[str]:
    root = root.resolve()
    files = {str(p.relative_to(root)) for p in root.rglob("*") if p.is_file()}
    pages: dict[str, _Page] = {}
    for rel in sorted(files):
        if not rel.endswith(".html") or rel.split(os.sep, 1)[0] == "_static":  # the theme's templates
            continue
        page = _Page()
        page.feed((root / rel).read_text(encoding="utf-8", errors="replace"))
        pages[rel] = page
    broken = []
    for rel, page in pages.items():
        here = os.path.dirname(rel)
        for link in set(page.links):
            parts = urlsplit(link)
            if parts.scheme or link.startswith(("//", "data:")):
                continue
            target = os.path.normpath(os.path.join(here, unquote(parts.path))) if parts.path else rel
            if target not in files and os.path.join(target, "index.html") in files:
                target = os.path.join(target, "index.html")
            if target not in files:
                broken.append(f"{rel}: {link} (no such file)")
            elif parts.fragment and target.endswith(".html") and unquote(parts.fragment) not in pages[target].ids:
                broken.append(f"{rel}: {link} (no such anchor)")
    return broken


def main(argv: list[str]) -> int:
    root = Path(argv[0] if argv else "docs/_build/html")
    if not (root / "index.html").exists():
        print(f"{root}: no built site (run sphinx-build first)", file=sys.stderr)
        return 2
    broken = broken_links(root)
    for line in broken:
        print(line)
    print(f"{len(broken)} broken internal links or images in {root}", file=sys.stderr)
    return 1 if broken else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
