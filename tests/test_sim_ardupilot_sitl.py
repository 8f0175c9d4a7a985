"""pymavlink with the ardupilotmega dialect flies `ecfleet sim --autopilot ardupilot` over real UDP."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega

from support.ports import free_udp_base
from support.simproc import Sim

CLIENT = Path(__file__).parent / "support" / "ardupilot_client.py"


@pytest.mark.slow  # `ecfleet sim` and a pymavlink client as child processes, real UDP
def test_pymavlink_flies_guided_takeoff_target_and_land(
    tmp_path: Path, rng: np.random.Generator, seed: int
) -> None:
    port = free_udp_base(1, rng)
    args = ["--autopilot", "ardupilot", "--vehicles", "1", "--base-port", str(port)]
    sim = Sim([*args, "--speedup", "4", "--seed", str(seed), "--no-sensor"], tmp_path / "sim.log")
    try:
        proc = subprocess.run(
            [sys.executable, str(CLIENT), str(port)],
            env={**os.environ, "MAVLINK20": "1"},
            capture_output=True,
            text=True,
            timeout=280,
            check=False,
        )
    finally:
        assert sim.stop() == 0, (tmp_path / "sim.log").read_text()[-2000:]
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["steps"][-1] == "on the ground", result
    assert (result["autopilot"], result["mav_type"], result["wire"]) == (3, 2, "2.0")
    assert result["takeoff_result"] == 0
    # Every message decodes with the ardupilotmega dialect, its own messages among them.
    assert result["bad"] == 0 and result["unknown"] == 0
    types = set(result["types"])
    assert {"AHRS", "AHRS2", "MEMINFO", "HEARTBEAT", "SYS_STATUS", "GLOBAL_POSITION_INT"} <= types
    assert {"LOCAL_POSITION_NED", "ATTITUDE", "GPS_RAW_INT", "BATTERY_STATUS"} <= types
    assert all(hasattr(ardupilotmega, f"MAVLink_{t.lower()}_message") for t in types)
    assert "Arming motors" in result["texts"] and "Disarming motors" in result["texts"]
