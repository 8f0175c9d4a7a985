"""best_known on the bench's scenarios: the paper's reference value, computed as the product does.

best_known is called as ``ecfleet simulate`` calls it, so it computes and caches under the
user's cache directory. ``python bench/best_known.py --long`` compares it with a much longer
independent search.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

from ecfleet.missions.ec.reference import best_known

_BENCH = Path(__file__).resolve().parent.parent / "bench" / "best_known.py"
_spec = importlib.util.spec_from_file_location("bench_best_known", _BENCH)
assert _spec is not None and _spec.loader is not None
bench = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench)


def test_the_paper_reference_value() -> None:
    """`shared/README.md`: H* = 0.078321 for the paper field, N = 8 (second minimum 0.086987)."""
    domain, field, n = bench.SCENARIOS["paper N=8"]
    assert best_known(domain, field, n).cost == pytest.approx(0.078321, abs=1e-6)
