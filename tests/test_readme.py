"""The README's getting-started code runs as written."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _getting_started_blocks() -> list[str]:
    text = (ROOT / "README.md").read_text()
    section = text.split("\n## Getting started", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"```python\n(.*?)```", section, flags=re.S)


def test_readme_getting_started_runs_as_written(capsys):
    blocks = _getting_started_blocks()
    assert blocks
    namespace: dict = {}
    for block in blocks:
        exec(compile(block, "README.md (Getting started)", "exec"), namespace)
    assert capsys.readouterr().out.strip()
