"""MAVProxy, ArduPilot's own ground station, flies `ecfleet sim --autopilot ardupilot` headless."""

from __future__ import annotations

import os
import queue
import re
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from support.ports import free_udp_base
from support.simproc import Sim

pytest.importorskip(
    "MAVProxy",
    reason="MAVProxy is not installed (pip install MAVProxy: it pulls opencv and vtk, so it is "
    "not in the test extra)",
)

TIMEOUT = 90.0  # real s for each expected line (a loaded host)
MODULES = "param,wp,mode,arm,cmdlong,misc,log"


class Console:
    """MAVProxy with its console on pipes: commands in, output lines read by one thread."""

    def __init__(self, port: int, state: Path) -> None:
        script = Path(sys.executable).parent / "mavproxy.py"
        argv = [sys.executable, str(script), f"--master=udpin:127.0.0.1:{port}"]
        argv += ["--source-system=255", "--nowait", f"--default-modules={MODULES}"]
        argv += [f"--state-basedir={state}"]
        self.proc = subprocess.Popen(
            argv,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            bufsize=1,
            env={**os.environ, "MAVLINK20": "1", "PYTHONUNBUFFERED": "1"},  # lines as printed
            cwd=state,
        )
        self.lines: queue.Queue[str] = queue.Queue()
        self.seen: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.put(line.rstrip("\n"))

    def send(self, command: str) -> None:
        assert self.proc.stdin is not None
        self.seen.append(f">>> {command}")
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()

    def expect(self, pattern: str) -> re.Match[str]:
        """Read output until a line matches ``pattern`` (at most :data:`TIMEOUT` real s)."""
        deadline = time.monotonic() + TIMEOUT
        while True:
            remaining = deadline - time.monotonic()
            assert remaining > 0, f"no line matching {pattern!r}:\n" + "\n".join(self.seen[-40:])
            try:
                line = self.lines.get(timeout=remaining)
            except queue.Empty:
                continue
            self.seen.append(line)
            match = re.search(pattern, line)
            if match:
                return match

    def poll(self, command: str, pattern: str, ok: Callable[[re.Match[str]], bool]) -> None:
        """Send ``command`` until a line matching ``pattern`` satisfies ``ok`` (bounded)."""
        deadline = time.monotonic() + TIMEOUT
        while time.monotonic() < deadline:
            self.send(command)
            if ok(self.expect(pattern)):
                return
            time.sleep(0.2)  # between polls of a state that changes on its own
        raise AssertionError(f"{command!r} never showed it:\n" + "\n".join(self.seen[-40:]))

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)
        self._reader.join(10)


@pytest.mark.slow  # `ecfleet sim` and MAVProxy as child processes, real UDP
def test_mavproxy_guided_arm_takeoff_wp_load_param_show_land(
    tmp_path: Path, rng: np.random.Generator, seed: int
) -> None:
    port = free_udp_base(1, rng)
    args = ["--autopilot", "ardupilot", "--vehicles", "1", "--base-port", str(port)]
    sim_log = tmp_path / "sim.log"
    sim = Sim([*args, "--speedup", "4", "--seed", str(seed), "--no-sensor"], sim_log)
    home = re.search(r"home lat (\S+) lon (\S+)", sim_log.read_text())
    assert home is not None
    # Item 0 is a placeholder at 0, 0: the vehicle gives its home back for it.
    mission = tmp_path / "mission.txt"
    mission.write_text(
        "QGC WPL 110\n"
        "0\t1\t0\t16\t0\t0\t0\t0\t0\t0\t0\t1\n"
        "1\t0\t3\t22\t0\t0\t0\t0\t0\t0\t10\t1\n"
        f"2\t0\t3\t16\t0\t0\t0\t0\t{float(home[1]) + 2e-4:.7f}\t{home[2]}\t10\t1\n"
    )
    console = Console(port, tmp_path)
    try:
        console.expect(r"Received \d+ parameters")
        # MAVProxy asks for streams every 15 s, and at once when the rate setting changes:
        # ArduCopter (and this vehicle) streams nothing but HEARTBEAT until asked.
        console.send("set streamrate 5")
        console.send("mode guided")
        console.expect(r"Mode GUIDED")
        console.send("arm throttle")
        console.expect(r"^ARMED")
        console.send("takeoff 10")
        console.expect(r"NAV_TAKEOFF: ACCEPTED")
        relative_alt = r"GLOBAL_POSITION_INT \{.*relative_alt : (-?\d+)"
        console.poll("status GLOBAL_POSITION_INT", relative_alt, lambda m: int(m[1]) > 9_500)
        console.send(f"wp load {mission}")
        console.expect(r"MISSION_ACK: TYPE_MISSION: ACCEPTED")
        console.send("wp list")
        first = console.expect(r"^16 0 (\S+) (\S+) ")  # item 0: NAV_WAYPOINT, MAV_FRAME_GLOBAL
        assert abs(float(first[1]) - float(home[1])) < 1e-6
        assert abs(float(first[2]) - float(home[2])) < 1e-6
        console.expect(r"Saved 3 waypoints")
        console.send("param show RTL_ALT")
        console.expect(r"RTL_ALT\s+1500")
        console.send("param show WPNAV_SPEED")
        console.expect(r"WPNAV_SPEED\s+\d+")
        console.send("mode land")
        console.expect(r"DO_SET_MODE: ACCEPTED")
        console.expect(r"^DISARMED")  # LAND disarms at touchdown
        landed = r"HEARTBEAT \{.*base_mode : (\d+), custom_mode : (\d+)"
        console.poll("status HEARTBEAT", landed, lambda m: (m[1], m[2]) == ("81", "9"))
        console.poll("status GLOBAL_POSITION_INT", relative_alt, lambda m: int(m[1]) < 200)
    finally:
        console.close()
        assert sim.stop() == 0, sim_log.read_text()[-2000:]
