"""best_known on the bench's scenarios: the paper's reference value, computed as the product does.

best_known is called as ``ecfleet simulate`` calls it, so it computes and caches under the
user's cache directory. ``python bench/best_known.py --long`` compares it with a much longer
independent search.
"""

from __future__ import annotations

import importlib.util
import json
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from ecfleet.missions.ec.reference import _write_whole, best_known

_BENCH = Path(__file__).resolve().parent.parent / "bench" / "best_known.py"
_spec = importlib.util.spec_from_file_location("bench_best_known", _BENCH)
assert _spec is not None and _spec.loader is not None
bench = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench)


def test_the_paper_reference_value() -> None:
    """`shared/README.md`: H* = 0.078321 for the paper field, N = 8 (second minimum 0.086987)."""
    domain, field, n = bench.SCENARIOS["paper N=8"]
    assert best_known(domain, field, n).cost == pytest.approx(0.078321, abs=1e-6)


def test_writers_of_one_cache_file_at_once_leave_one_whole_file(tmp_path: Path) -> None:
    """Two processes (parallel test workers, a sweep) may compute the same reference together."""
    path = tmp_path / "best-0123456789abcdef.json"
    texts = [json.dumps({"writer": i, "sites": [[float(i)] * 2] * 20_000}) for i in range(8)]
    with ThreadPoolExecutor(8) as pool:
        list(pool.map(lambda text: _write_whole(path, text), texts * 4))
    assert path.read_text() in texts
    assert [p.name for p in tmp_path.iterdir()] == [path.name]  # no temporary file left
