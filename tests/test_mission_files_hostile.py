"""Hostile mission files through `simulate --config`, `sim --config` and `mission run`.

Each file must be refused at parse time with exit code 2 and exactly one stderr line
``ecfleet: error: FILE: FIELD ...`` (no traceback, no socket bound, no output folder made),
and the whole set must stay far below 1 GB of memory.
"""

from __future__ import annotations

import json
import resource
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ecfleet.errors import ConfigError
from ecfleet.missions.cli import main
from ecfleet.missions.files.config import load_mission

PAPER = (Path(__file__).parent / "data" / "every-table.toml").read_text()
SQUARE = "vertices = [[0.0, 0.0], [100.0, 0.0], [100.0, 100.0], [0.0, 100.0]]"


def sub(old: str, new: str) -> bytes:
    """The paper example with the first ``old`` replaced by ``new``."""
    assert old in PAPER, old
    return PAPER.replace(old, new, 1).encode()


def add(text: str) -> bytes:
    """The paper example with ``text`` appended."""
    return (PAPER + "\n" + text + "\n").encode()


def polygon(k: int, radius: float = 50.0) -> str:
    t = np.linspace(0.0, 2.0 * np.pi, k, endpoint=False)
    pts = np.column_stack([50.0 + radius * np.cos(t), 50.0 + radius * np.sin(t)])
    return "vertices = [" + ", ".join(f"[{float(a)!r}, {float(b)!r}]" for a, b in pts) + "]"


def _garbage(n: int) -> bytes:
    return bytes(np.random.default_rng(n).integers(0, 256, n, dtype=np.uint8))


CASES: dict[str, bytes] = {
    # -- encoding and size
    "latin-1": sub('name = "paper-100m"', 'name = "caf\xe9"').decode().encode("latin-1"),
    "utf-16": PAPER.encode("utf-16"),
    "binary-garbage": _garbage(4096),
    "nul-bytes": b"\x00" * 64,
    "bom-then-garbage": b"\xef\xbb\xbf" + _garbage(256),
    "bom-inside-a-key": sub("altitude = 10.0", "alti\ufefftude = 10.0"),
    "empty": b"",
    "whitespace-only": b"  \n\t\n",
    "comment-only": b"# nothing here\n",
    "over-1-MiB": add("# " + "x" * (1 << 20)),
    "100000-vertices": sub(SQUARE, polygon(100_000)),
    # -- TOML structure
    "deep-arrays": b"a = " + b"[" * 100_000 + b"]" * 100_000,
    "deep-inline-tables": b"a = " + b"{b = " * 50_000 + b"1" + b"}" * 50_000,
    "unterminated-string": b'[mission]\nname = "paper\n',
    "duplicate-key": sub("altitude = 10.0", "altitude = 10.0\naltitude = 11.0"),
    "duplicate-table": add("[mission]\nname = 'again'"),
    "unknown-table": add("[weather]\nwind = 3"),
    "unknown-key-mission": sub("altitude = 10.0", "altitud = 10.0"),
    "unknown-key-vehicles": sub("count = 8", "count = 8\ncolour = 'red'"),
    "unknown-key-sim": sub("max_speed = 10.0", "max_sped = 10.0"),
    "unknown-key-truth": sub("noise_std = 0.5", "noise = 0.5"),
    "unknown-key-bump": sub("amplitude = 5.0", "amplitude = 5.0\nsigma = 2"),
    "table-as-number": ("mission = 3\n" + PAPER[PAPER.index("[origin]") :]).encode(),
    "array-of-mission-tables": sub("[mission]", "[[mission]]"),
    "domain-as-array": sub("[domain]\n" + SQUARE, "domain = [1, 2]"),
    "truth-as-number": sub("[truth]\nnoise_std = 0.5", "truth = 5\n[truthy]\nnoise_std = 0.5"),
    # -- [mission]
    "altitude-1e9": sub("altitude = 10.0", "altitude = 1e9"),
    "altitude-0": sub("altitude = 10.0", "altitude = 0"),
    "altitude-negative": sub("altitude = 10.0", "altitude = -5.0"),
    "altitude-nan": sub("altitude = 10.0", "altitude = nan"),
    "altitude-inf": sub("altitude = 10.0", "altitude = inf"),
    "altitude-string": sub("altitude = 10.0", 'altitude = "10"'),
    "altitude-nan-string": sub("altitude = 10.0", 'altitude = "nan"'),
    "altitude-bool": sub("altitude = 10.0", "altitude = true"),
    "altitude-huge-int": sub("altitude = 10.0", "altitude = " + "9" * 400),
    "altitude-array": sub("altitude = 10.0", "altitude = [10.0]"),
    "altitude-step-stack": sub("altitude = 10.0", "altitude = 200.0").replace(
        b"altitude_step = 2.0", b"altitude_step = 49.0"
    ),
    "altitude-step-negative": sub("altitude_step = 2.0", "altitude_step = -1.0"),
    "step-timeout-1e-9": sub("step_timeout = 30.0", "step_timeout = 1e-9"),
    "step-timeout-huge": sub("step_timeout = 30.0", "step_timeout = 1e12"),
    "arrival-tolerance-0": sub("arrival_tolerance = 0.5", "arrival_tolerance = 0"),
    "arrival-tolerance-huge": sub("arrival_tolerance = 0.5", "arrival_tolerance = 1e9"),
    "min-vehicles-over-count": sub("min_vehicles = 2", "min_vehicles = 9"),
    "sampling-unknown": sub('sampling = "arrival"', 'sampling = "sometimes"'),
    "end-action-unknown": sub('end_action = "land"', 'end_action = "crash"'),
    "name-10000-chars": sub('name = "paper-100m"', f'name = "{"n" * 10_000}"'),
    "name-control-chars": sub('name = "paper-100m"', 'name = "a\\u0007b\\nc"'),
    # -- [origin]
    "origin-altitude-1e300": sub("altitude = 30.0", "altitude = 1e300"),
    "origin-altitude-deep": sub("altitude = 30.0", "altitude = -20000.0"),
    "latitude-91": sub("latitude = 45.4064", "latitude = 91.0"),
    "longitude-nan": sub("longitude = 11.8768", "longitude = nan"),
    # -- [domain]
    "domain-missing": sub("[domain]\n" + SQUARE, ""),
    "two-vertices": sub(SQUARE, "vertices = [[0, 0], [1, 1]]"),
    "bow-tie": sub(SQUARE, "vertices = [[0, 0], [100, 100], [100, 0], [0, 100]]"),
    "hole-outside": sub(SQUARE, SQUARE + "\nholes = [[[200, 200], [210, 200], [210, 210]]]"),
    "hole-splits-area": sub(
        SQUARE, SQUARE + "\nholes = [[[50, 0], [100, 50], [50, 100], [0, 50]]]"
    ),
    "holes-not-a-list": sub(SQUARE, SQUARE + '\nholes = "pond"'),
    "domain-file-missing": sub(SQUARE, 'file = "nowhere.geojson"'),
    "domain-file-and-vertices": sub(SQUARE, SQUARE + '\nfile = "area.geojson"'),
    "zero-area": sub(SQUARE, "vertices = [[0, 0], [50, 50], [100, 100]]"),
    "all-same-point": sub(SQUARE, "vertices = [[1, 1], [1, 1], [1, 1], [1, 1]]"),
    "vertices-1e300": sub(SQUARE, "vertices = [[0, 0], [1e300, 0], [1e300, 1e300], [0, 1e300]]"),
    "vertices-2e5": sub(SQUARE, "vertices = [[0, 0], [2e5, 0], [2e5, 2e5], [0, 2e5]]"),
    "1001-vertices": sub(SQUARE, polygon(1001)),
    "vertices-string": sub(SQUARE, 'vertices = "square"'),
    "vertex-triple": sub(SQUARE, "vertices = [[0, 0, 0], [1, 0, 0], [1, 1, 0]]"),
    "vertex-string-nan": sub(SQUARE, 'vertices = [[0, 0], [100, 0], ["nan", 100]]'),
    "vertices-empty": sub(SQUARE, "vertices = []"),
    "tiny-domain": sub(SQUARE, "vertices = [[0, 0], [1e-9, 0], [1e-9, 1e-9], [0, 1e-9]]"),
    # -- [vehicles]
    "count-0": sub("count = 8", "count = 0"),
    "count-negative": sub("count = 8", "count = -3"),
    "count-255": sub("count = 8", "count = 255"),
    "count-huge": sub("count = 8", "count = 1000000000000000000000000000000"),
    "count-string": sub("count = 8", 'count = "8"'),
    "count-float": sub("count = 8", "count = 1.5"),
    "base-port-0": sub("base_port = 14540", "base_port = 0"),
    "base-port-privileged": sub("base_port = 14540", "base_port = 80"),
    "base-port-overflow": sub("base_port = 14540", "base_port = 65530"),
    "ports-wrong-length": sub("base_port = 14540", "ports = [15000, 15001]"),
    "ports-duplicate": sub("count = 8", "count = 2\nports = [15000, 15000]"),
    "system-ids-duplicate": sub("count = 8", "count = 2\nsystem_ids = [3, 3]"),
    "system-id-255": sub("count = 8", "count = 2\nsystem_ids = [1, 255]"),
    "host-empty": sub('host = "127.0.0.1"', 'host = ""'),
    "host-bad-syntax": sub('host = "127.0.0.1"', 'host = "not a host!"'),
    "host-300-chars": sub('host = "127.0.0.1"', f'host = "{"a" * 300}"'),
    "host-number": sub('host = "127.0.0.1"', "host = 127"),
    "starts-outside": sub("count = 8", "count = 2\nstarts = [[5, 5], [500, 5]]"),
    "starts-duplicate": sub("count = 8", "count = 2\nstarts = [[5, 5], [5, 5]]"),
    "starts-wrong-count": sub("count = 8", "count = 2\nstarts = [[5, 5]]"),
    # -- [estimator]
    "grid-step-5e-324": sub("grid_step = 5.0", "grid_step = 5e-324"),
    "grid-step-0.05": sub("grid_step = 5.0", "grid_step = 0.05"),
    "grid-step-0.05-bounded": sub("grid_step = 5.0", "grid_step = 0.05").replace(
        b'kind = "exact"', b'kind = "bounded"'
    ),
    "grid-step-huge": sub("grid_step = 5.0", "grid_step = 1e9"),
    "kernel-width-1e-300": sub("kernel_width = 200.0", "kernel_width = 1e-300"),
    "kernel-width-1e300": sub("kernel_width = 200.0", "kernel_width = 1e300"),
    "kernel-variance-0": sub("kernel_variance = 1.0", "kernel_variance = 0"),
    "kernel-variance-1e300": sub("kernel_variance = 1.0", "kernel_variance = 1e300"),
    "noise-variance-1e-300": sub("noise_variance = 0.25", "noise_variance = 1e-300"),
    "estimator-unknown": sub('kind = "exact"', 'kind = "gp"'),
    "continuous-exact-memory": sub('sampling = "arrival"', 'sampling = "continuous"'),
    # -- [planner]
    "planner-unknown": sub('name = "maxvar"', 'name = "greedy"'),
    "max-iterations-huge": sub("max_iterations = 600", "max_iterations = 10000000"),
    "max-iterations-0": sub("max_iterations = 600", "max_iterations = 0"),
    "step-mean-huge": sub("step_mean = 10.0", "step_mean = 1e9"),
    # -- [truth]
    "bump-amplitude-1e200": sub("amplitude = 20.0", "amplitude = 1e200"),
    "bump-amplitude-negative": sub("amplitude = 20.0", "amplitude = -1.0"),
    "bump-width-0": sub("width = 400.0", "width = 0"),
    "bump-width-1e300": sub("width = 400.0", "width = 1e300"),
    "bump-centre-1e300": sub("centre = [20.0, 20.0]", "centre = [1e300, 0.0]"),
    "bump-centre-string": sub("centre = [20.0, 20.0]", 'centre = "middle"'),
    "bumps-empty": sub("[[truth.bumps]]", "bumps = []\n[[truth.bumpz]]"),
    "noise-std-negative": sub("noise_std = 0.5", "noise_std = -1.0"),
    "noise-std-1e300": sub("noise_std = 0.5", "noise_std = 1e300"),
    "sensor-rate-0": sub("sensor_rate_hz = 5.0", "sensor_rate_hz = 0"),
    "sensor-rate-huge": sub("sensor_rate_hz = 5.0", "sensor_rate_hz = 1e9"),
    # -- [sensor]
    "sensor-range-inverted": add("[sensor]\nrange = [5.0, -5.0]"),
    "sensor-range-empty": add("[sensor]\nrange = [1.0, 1.0]"),
    "sensor-range-nan": add("[sensor]\nrange = [nan, 5.0]"),
    "sensor-range-inf": add("[sensor]\nrange = [-inf, inf]"),
    "sensor-range-1e300": add("[sensor]\nrange = [-1e300, 1e300]"),
    "sensor-range-number": add("[sensor]\nrange = 5"),
    "sensor-range-three": add("[sensor]\nrange = [0, 1, 2]"),
    "sensor-range-strings": add('[sensor]\nrange = ["low", "high"]'),
    "sensor-range-below-truth": add("[sensor]\nrange = [0.0, 10.0]"),
    "sensor-unknown-key": add("[sensor]\nunits = 'ppm'"),
    # -- [sim] and [log]
    "max-speed-1e9": sub("max_speed = 10.0", "max_speed = 1e9"),
    "max-speed-0": sub("max_speed = 10.0", "max_speed = 0"),
    "takeoff-altitude-huge": sub("max_descent = 2.0", "max_descent = 2.0\ntakeoff_altitude = 1e6"),
    "gcs-port-70000": sub("max_descent = 2.0", "max_descent = 2.0\ngcs_port = 70000"),
    "gcs-port-on-a-vehicle": sub("max_descent = 2.0", "max_descent = 2.0\ngcs_port = 14541"),
    "estimate-interval-0": sub("estimate_interval = 1", "estimate_interval = 0"),
    "estimate-interval-huge": sub("estimate_interval = 1", "estimate_interval = 1000000000000"),
}


def test_enough_hostile_cases() -> None:
    assert len(CASES) >= 80


def _commands(path: Path, out: Path) -> list[list[str]]:
    return [
        ["simulate", "--config", str(path)],
        ["sim", "--config", str(path)],
        ["mission", "run", str(path), "--out", str(out), "--quiet", "--connect-timeout", "1"],
    ]


@pytest.mark.parametrize("name", sorted(CASES))
def test_hostile_file_gives_one_line_and_exit_2(
    tmp_path: Path, name: str, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / f"{name}.toml"
    path.write_bytes(CASES[name])
    # Refused by the reader itself, so no command gets as far as serving or flying.
    with pytest.raises(ConfigError) as info:
        load_mission(path)
    expected = f"ecfleet: error: {info.value}"
    assert "\n" not in expected and expected.startswith(f"ecfleet: error: {path}: ")
    out = tmp_path / "out"
    for argv in _commands(path, out):
        assert main(argv) == 2, argv
        captured = capsys.readouterr()
        assert captured.err.splitlines() == [expected], argv
        assert captured.out == "", argv
    assert not out.exists()  # mission run stopped before making its folder or binding a socket


_CHILD = """
import json, sys
from pathlib import Path
from ecfleet.missions.cli import main
failures = []
for path in json.loads(sys.argv[1]):
    out = Path(path + ".out")
    for argv in ({commands}):
        if main(argv) != 2:
            failures.append(argv)
print(json.dumps(failures))
"""


@pytest.mark.slow  # a child process
def test_all_hostile_files_stay_under_1_gb_in_one_process(tmp_path: Path) -> None:
    paths = []
    for name, body in CASES.items():
        path = tmp_path / f"{name}.toml"
        path.write_bytes(body)
        paths.append(str(path))
    commands = (
        '["simulate", "--config", path], ["sim", "--config", path], '
        '["mission", "run", path, "--out", str(out), "--quiet"]'
    )
    proc = subprocess.run(
        [sys.executable, "-c", _CHILD.format(commands=commands), json.dumps(paths)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert json.loads(proc.stdout) == []
    assert "Traceback" not in proc.stderr
    assert len(proc.stderr.splitlines()) == 3 * len(CASES)
    peak_kib = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss  # KiB on Linux
    assert peak_kib < 1024 * 1024, f"peak RSS {peak_kib / 1024:.0f} MiB"


def test_a_leading_bom_on_a_valid_file_is_accepted(tmp_path: Path) -> None:
    path = tmp_path / "bom.toml"
    path.write_bytes(b"\xef\xbb\xbf" + PAPER.encode())
    assert load_mission(path).vehicles.count == 8
