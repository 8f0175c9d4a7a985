"""The functional core imports no I/O: no asyncio, socket, time or random in pure modules."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FORBIDDEN = {
    "asyncio",
    "socket",
    "time",
    "random",
    "selectors",
    "threading",
    "subprocess",
    "concurrent",
    "multiprocessing",
}

# Pure packages in full, plus the pure modules of the packages that also hold I/O.
PURE_DIRS = ["estimation", "coverage"]
# (missions/ec/reference.py is not listed: it caches on disk and runs a thread pool.)
PURE_MODULES = [
    "fleet/mavlink/codec.py",
    "fleet/mavlink/px4.py",
    "fleet/mavlink/frames.py",
    "fleet/sim/physics.py",
    "fleet/sim/vehicle.py",
    "fleet/sim/messages.py",
    "fleet/sim/protocol.py",
    "fleet/gcs/state.py",
    "fleet/gcs/readings.py",
    "fleet/gcs/streaming.py",
    "fleet/gcs/telemetry.py",
    "missions/ec/planner.py",
    "missions/ec/activation.py",
    "missions/ec/gradient.py",
    "missions/ec/draws.py",
]


def _pure_files() -> list[Path]:
    files = [p for d in PURE_DIRS for p in sorted((ROOT / d).glob("*.py"))]
    return files + [ROOT / m for m in PURE_MODULES]


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module.split(".")[0])
    return names


@pytest.mark.parametrize("path", _pure_files(), ids=lambda p: str(p.relative_to(ROOT)))
def test_pure_module_imports_no_io(path: Path) -> None:
    bad = _imports(path) & FORBIDDEN
    assert not bad, f"{path.relative_to(ROOT)} imports {sorted(bad)}"


def test_pure_modules_exist() -> None:
    missing = [str(p.relative_to(ROOT)) for p in _pure_files() if not p.exists()]
    assert not missing, f"listed pure modules are gone: {missing}"
