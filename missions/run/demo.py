"""Pieces of `ecfleet demo`: port checks, the simulator child process, the review plots."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path
from types import TracebackType

from ecfleet.errors import RunFailure
from ecfleet.fleet.mavlink.errors import FleetError, PortInUse
from ecfleet.fleet.mavlink.transport import first_busy_udp_port

READY_TIMEOUT_S = 30.0


class SimulatorFailed(FleetError, RunFailure):
    """The simulator child process did not start."""


def check_ports_free(host: str, ports: list[int]) -> None:
    """Raise :class:`PortInUse` (one line, exit 2) for the first UDP port already bound."""
    busy = first_busy_udp_port(host, ports)
    if busy is not None:
        raise PortInUse(host, busy)


class SimulatorProcess:
    """``ecfleet sim`` as a child process, stopped on every exit path.

    Its output goes to ``sim.log`` beside the mission log; entering waits (bounded) until
    it prints its ready line.
    """

    def __init__(
        self,
        config: Path,
        *,
        vehicles: int,
        base_port: int,
        speedup: float,
        seed: int,
        log_dir: Path | None = None,
    ) -> None:
        self.args = [
            sys.executable,
            "-m",
            "ecfleet.missions.cli",
            "sim",
            "--config",
            str(config),
            "--vehicles",
            str(vehicles),
            "--base-port",
            str(base_port),
            "--speedup",
            str(speedup),
            "--seed",
            str(seed),
            # Self-contained: the demo's vehicles do not appear in a ground station on 14550.
            "--gcs-port",
            "0",
        ]
        self.log_dir = log_dir
        self.proc: subprocess.Popen[bytes] | None = None
        self._log_path: Path | None = None

    def __enter__(self) -> SimulatorProcess:
        log_dir = self.log_dir or Path.cwd()
        self._log_path = log_dir / "sim.log"
        with open(self._log_path, "wb") as out:
            self.proc = subprocess.Popen(
                self.args, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL
            )
        try:
            self._wait_ready()
        except BaseException:
            self.stop()
            raise
        return self

    def _wait_ready(self) -> None:
        assert self.proc is not None and self._log_path is not None
        deadline = time.monotonic() + READY_TIMEOUT_S
        while time.monotonic() < deadline:
            text = self._log_path.read_text(errors="replace")
            if "ready" in text.lower():
                return
            if self.proc.poll() is not None:
                last = (text.strip().splitlines() or ["(no output)"])[-1]
                raise SimulatorFailed(
                    f"the simulator exited with code {self.proc.returncode}: {last}"
                )
            time.sleep(0.05)
        raise SimulatorFailed(
            f"the simulator printed no ready line within {READY_TIMEOUT_S:g} s (see {self._log_path})"
        )

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()

    def stop(self) -> None:
        """Interrupt the simulator, then kill it if it does not exit within 5 s."""
        if self.proc is None or self.proc.poll() is not None:
            return
        self.proc.send_signal(signal.SIGINT)
        try:
            self.proc.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout=5.0)


def write_plots(log_path: Path, out_dir: Path) -> list[Path]:
    """The review figures of a mission log (see ``ecfleet log plot``)."""
    from ecfleet.logs.reader import MissionLogReader
    from ecfleet.missions.review.plots import plot_log

    with MissionLogReader(log_path) as reader:
        return list(plot_log(reader, out_dir))
