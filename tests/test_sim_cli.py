"""`ecfleet sim` as a subprocess: heartbeats to a pymavlink client, clean SIGINT, one-line port error."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time

import pytest
from pymavlink import mavutil

from support.ports import free_udp_base, free_udp_port

# Slow: each test starts `ecfleet sim` as a process and talks to it over UDP.
pytestmark = pytest.mark.slow

WAIT = 30.0  # real seconds, bound of each wait (never reached when things work)


def _ecfleet(*args: str) -> list[str]:
    return [sys.executable, "-m", "ecfleet.missions.cli", *args]


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONUNBUFFERED": "1"}


def test_sim_serves_heartbeats_and_exits_cleanly_on_sigint() -> None:
    port = free_udp_base(2)  # vehicle 2 sends to port + 1: no other test's ground station
    conn = mavutil.mavlink_connection(
        f"udpin:127.0.0.1:{port}", source_system=255, source_component=190
    )
    proc = subprocess.Popen(
        _ecfleet(
            "sim",
            "--vehicles",
            "2",
            "--base-port",
            str(port),
            "--seed",
            "3",
            "--speedup",
            "2",
            "--gcs-port",
            "0",
        ),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=_env(),
    )
    try:
        lines = []
        deadline = time.monotonic() + WAIT
        while time.monotonic() < deadline:
            line = proc.stdout.readline()
            assert line, f"sim exited early: {proc.stderr.read()}"
            lines.append(line.strip())
            if line.startswith("ready"):
                break
        vehicle_lines = [ln for ln in lines if ln.startswith("vehicle")]
        assert len(vehicle_lines) == 2
        assert (
            "sysid 1" in vehicle_lines[0]
            and f":{port}" in vehicle_lines[0]
            and "lat 45.4" in vehicle_lines[0]
        )
        assert "sysid 2" in vehicle_lines[1] and f":{port + 1}" in vehicle_lines[1]
        hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=WAIT)
        assert (
            hb is not None
            and hb.get_srcSystem() == 1
            and hb.autopilot == mavutil.mavlink.MAV_AUTOPILOT_PX4
        )
        conn.mav.command_long_send(1, 1, 31999, 0, 0, 0, 0, 0, 0, 0, 0)
        ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=WAIT)
        assert ack is not None and ack.result == mavutil.mavlink.MAV_RESULT_UNSUPPORTED
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=WAIT)
        assert proc.returncode == 0, err
        assert "Traceback" not in err
    finally:
        conn.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_sim_exits_on_sigterm() -> None:
    proc = subprocess.Popen(
        _ecfleet("sim", "--vehicles", "1", "--base-port", str(free_udp_port())),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=_env(),
    )
    try:
        assert proc.stdout.readline().startswith("vehicle")
        assert proc.stdout.readline().startswith("ready")
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=WAIT)
        assert proc.returncode == 0, err
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_port_in_use_is_a_one_line_error_with_exit_2() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        busy = taken.getsockname()[1]
        result = subprocess.run(
            _ecfleet(
                "sim",
                "--vehicles",
                "1",
                "--base-port",
                str(free_udp_port()),
                "--local-base-port",
                str(busy),
                "--gcs-port",
                "0",
            ),
            capture_output=True,
            text=True,
            timeout=WAIT,
            env=_env(),
        )
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and str(busy) in lines[0] and "in use" in lines[0]


def test_bad_config_file_is_a_one_line_error_with_exit_2(tmp_path) -> None:
    path = tmp_path / "bad.toml"
    path.write_text("[domain]\nvertices = [[0.0, 0.0], [1.0, 0.0]]\n")
    result = subprocess.run(
        _ecfleet("sim", "--config", str(path)),
        capture_output=True,
        text=True,
        timeout=WAIT,
        env=_env(),
    )
    assert result.returncode == 2
    assert (
        result.stderr.strip()
        == f"ecfleet: error: {path}: domain.vertices must have at least 3 points, got 2"
    )
