"""benchmarks/regenerate.py: its dry run covers every benchmark directory README "## Performance" cites."""
import importlib.util
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _regenerate():
    spec = importlib.util.spec_from_file_location("regenerate", ROOT / "benchmarks" / "regenerate.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_dry_run_lists_every_directory_the_readme_cites(capsys):
    readme = (ROOT / "README.md").read_text()
    performance = readme.split("## Performance", 1)[1].split("\n## ", 1)[0]
    cited = set(re.findall(r"benchmarks/(\w+)/", performance))
    assert {"results", "fast_exact", "peers", "peers_set", "problem_set", "control_step"} <= cited
    assert _regenerate().main(["--dry-run"]) == 0
    listed = set(re.findall(r"-> benchmarks/(\w+)/", capsys.readouterr().out))
    assert cited <= listed


def test_without_gurobi_its_method_specs_are_dropped(capsys):
    regenerate = _regenerate()
    cmd = regenerate.command("fast_exact", "DIR", gurobi=False)
    assert not [t for t in cmd if "GUROBI" in t] and "miqp:SCIP" in cmd
    assert cmd[-3:] == ["--out", "DIR", "--no-progress"]
    assert "miqp:GUROBI:bigm" in capsys.readouterr().out
