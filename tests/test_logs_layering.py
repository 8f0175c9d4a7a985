"""logs/ is the MCAP layer: no module in it imports the mission model (ecfleet.missions)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LOG_MODULES = sorted((ROOT / "logs").glob("*.py"))


def _imported_modules(path: Path) -> set[str]:
    """Absolute module names imported by ``path``, relative imports resolved inside ecfleet.logs."""
    tree = ast.parse(path.read_text(), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = ".".join(["ecfleet", "logs"][: 3 - node.level])
                module = f"{base}.{node.module}" if node.module else base
            else:
                module = node.module or ""
            names.add(module)
            names.update(f"{module}.{alias.name}" for alias in node.names)
    return names


@pytest.mark.parametrize("path", LOG_MODULES, ids=lambda p: p.name)
def test_log_module_does_not_import_missions(path: Path) -> None:
    bad = {
        n
        for n in _imported_modules(path)
        if n == "ecfleet.missions" or n.startswith("ecfleet.missions.")
    }
    assert not bad, f"logs/{path.name} imports {sorted(bad)}"


def test_the_check_sees_every_import_form(tmp_path: Path) -> None:
    probe = tmp_path / "probe.py"
    probe.write_text(
        "import ecfleet.missions.files.config\nfrom ecfleet import missions\n"
        "def f():\n    from ecfleet.missions.ec.model import build_model\n"
    )
    found = _imported_modules(probe)
    assert {
        "ecfleet.missions.files.config",
        "ecfleet.missions",
        "ecfleet.missions.ec.model",
    } <= found
    assert len(LOG_MODULES) >= 8
