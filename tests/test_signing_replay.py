"""Replay protection per vehicle and across restarts: captured signed frames are never obeyed twice.

Frames are captured from pymavlink (the independent signer) and replayed to the other socket of
the same simulated vehicle, and into a simulator restarted after a clean exit or a SIGKILL.
"""

from __future__ import annotations

import asyncio
import dataclasses
import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ecfleet.fleet.mavlink.clock import ScaledClock
from ecfleet.fleet.mavlink.codec import MavlinkCodec, Message, mavlink
from ecfleet.fleet.mavlink.signing import (
    KEY_BYTES,
    RESERVATION,
    MessageSigning,
    SigningSnapshot,
    create_key_file,
    timestamp_of,
)
from ecfleet.fleet.mavlink.signing_state import (
    SigningStateError,
    SigningStateFile,
    key_fingerprint,
)
from ecfleet.fleet.sim.simulator import FleetSimulator
from ecfleet.missions.run import sim_setup

from support.ports import free_udp_port

WAIT = 20.0  # real seconds, bound of every UDP wait (never reached when things work)
ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM


class WallClock:
    """A settable Unix clock."""

    def __init__(self, t: float = 1.8e9) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


class MemoryStore:
    """A :class:`SigningStore` in memory, recording every snapshot written."""

    def __init__(self) -> None:
        self.saved: list[SigningSnapshot] = []

    def load(self) -> SigningSnapshot | None:
        return self.saved[-1] if self.saved else None

    def save(self, snapshot: SigningSnapshot) -> None:
        self.saved.append(snapshot)


def heartbeat() -> Message:
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE, 3
    )


# ------------------------------------------------------------------ sans-I/O
def test_a_frame_accepted_on_one_link_is_a_replay_on_every_link_of_the_system(
    rng: np.random.Generator,
) -> None:
    key = rng.bytes(KEY_BYTES)
    sender = MavlinkCodec(245, 190, MessageSigning(key, WallClock()).link(3))
    vehicle = MessageSigning(key, WallClock())
    offboard, gcs_link = MavlinkCodec(1, 1, vehicle.link(0)), MavlinkCodec(1, 1, vehicle.link(1))
    frame = sender.encode(heartbeat())
    assert offboard.feed_datagram(frame) != []
    assert gcs_link.feed_datagram(frame) == []
    assert MavlinkCodec(1, 1, vehicle.link(0)).feed_datagram(frame) == []  # a new peer codec too
    assert vehicle.stats.drops["replayed"] == 2
    # Another system (another vehicle) has a table of its own: the frame is new there.
    other = MavlinkCodec(2, 1, MessageSigning(key, WallClock()).link(0))
    assert other.feed_datagram(frame) != []


def test_no_frame_accepted_before_a_crash_is_accepted_after_it(seed: int) -> None:
    """Whenever the system stops without a clean exit, the store covers every accepted frame."""
    rng = np.random.default_rng(seed)
    key = rng.bytes(KEY_BYTES)
    peer_clock, clock = WallClock(), WallClock()
    peers = [MavlinkCodec(245, 190, MessageSigning(key, peer_clock).link(i)) for i in range(3)]
    store = MemoryStore()
    vehicle = MessageSigning(key, clock, store=store)
    rx = MavlinkCodec(1, 1, vehicle.link(0))
    accepted: list[bytes] = []
    for _ in range(int(rng.integers(20, 400))):
        step = float(rng.exponential(0.05))
        peer_clock.t += step
        clock.t += step
        frame = peers[int(rng.integers(len(peers)))].encode(heartbeat())
        if rx.feed_datagram(frame):
            accepted.append(frame)
            stamp = int.from_bytes(frame[-12:-6], "little")
            assert stamp <= store.saved[-1].timestamp  # stored before it was accepted
        if rng.random() < 0.3:
            MavlinkCodec(1, 1, vehicle.link(1)).encode(heartbeat())  # the vehicle sends too
    assert accepted and len(store.saved) < 2 + len(accepted)  # not one write per frame
    clock.t += float(rng.uniform(0.0, 30.0))  # restarted within half a minute
    restarted = MessageSigning(key, clock, store=store)
    for link in (0, 1):
        rx2 = MavlinkCodec(1, 1, restarted.link(link))
        assert not any(rx2.feed_datagram(f) for f in accepted)
    peer_clock.t = clock.t + RESERVATION / 100_000 + 0.01  # a genuine frame sent after the restart
    assert MavlinkCodec(1, 1, restarted.link(0)).feed_datagram(peers[0].encode(heartbeat()))


def test_a_clean_exit_stores_the_exact_state_and_a_restart_takes_it_over(
    rng: np.random.Generator,
) -> None:
    key = rng.bytes(KEY_BYTES)
    clock = WallClock()
    sender = MavlinkCodec(245, 190, MessageSigning(key, clock).link(0))
    store = MemoryStore()
    vehicle = MessageSigning(key, clock, store=store)
    frames = [sender.encode(heartbeat()) for _ in range(5)]
    assert all(MavlinkCodec(1, 1, vehicle.link(0)).feed_datagram(f) for f in frames)
    vehicle.close()
    assert store.saved[-1].clean and store.saved[-1].streams == {
        (245, 190, 0): int.from_bytes(frames[-1][-12:-6], "little")
    }
    restarted = MessageSigning(key, clock, store=store)
    assert not any(MavlinkCodec(1, 1, restarted.link(1)).feed_datagram(f) for f in frames)
    # Nothing is refused that a fresh state would accept: the next frame passes at once.
    assert MavlinkCodec(1, 1, restarted.link(1)).feed_datagram(sender.encode(heartbeat()))
    assert restarted.timestamp >= store.saved[-2].timestamp  # max(stored, clock)


def test_the_state_file_round_trips_without_the_key_and_a_damaged_one_refuses_the_past(
    tmp_path: Path, rng: np.random.Generator
) -> None:
    key = rng.bytes(KEY_BYTES)
    state = SigningStateFile(tmp_path / "state", key, 7)
    assert state.load() is None
    snap = SigningSnapshot(123_456, 100, {(245, 190, 0): 123_000, (255, 0, 1): 99}, clean=True)
    state.save(snap)
    assert SigningStateFile(tmp_path / "state", key, 7).load() == snap
    assert state.path.name == f"{key_fingerprint(key)}-7.json"
    assert key.hex() not in state.path.read_text()
    assert state.path.stat().st_mode & 0o777 == 0o600
    assert (tmp_path / "state").stat().st_mode & 0o777 == 0o700
    assert SigningStateFile(tmp_path / "state", rng.bytes(KEY_BYTES), 7).load() is None
    for damage in (
        b"{not json",
        b'{"version": 1}',
        json.dumps({**json.loads(state.path.read_bytes()), "floor": -1}).encode(),
    ):
        state.path.write_bytes(damage)
        reread = SigningStateFile(tmp_path / "state", key, 7)
        before = timestamp_of(time.time())
        got = reread.load()
        assert reread.damaged and got is not None and not got.clean and got.timestamp >= before
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(SigningStateError, match=r"file/x cannot be created .*--signing-state"):
        SigningStateFile(blocker / "x", key, 1)


# ------------------------------------------------------------------ pymavlink over real UDP
class Peer:
    """A pymavlink ground station on a UDP socket, signing with ``key`` on signing link ``link_id``."""

    def __init__(self, port: int, key: bytes, link_id: int = 1) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.setblocking(False)
        self.mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.mav.signing.secret_key = key
        self.mav.signing.sign_outgoing = True
        self.mav.signing.link_id = link_id
        self.mav.signing.timestamp = timestamp_of(time.time())
        self.seen: list[Message] = []
        self.vehicle: tuple[str, int] | None = None

    def close(self) -> None:
        self.sock.close()

    def drain(self) -> None:
        while True:
            try:
                data, address = self.sock.recvfrom(65535)
            except BlockingIOError:
                return
            self.vehicle = (address[0], address[1])
            self.seen += [
                m for m in self.mav.parse_buffer(data) or () if m.get_type() != "BAD_DATA"
            ]

    async def wait_for(self, kind: str, cmd: int | None = None) -> Message:
        start = len(self.seen)
        async with asyncio.timeout(WAIT):
            while True:
                self.drain()
                for msg in self.seen[start:]:
                    if msg.get_type() == kind and (cmd is None or msg.command == cmd):
                        return msg
                start = len(self.seen)
                await asyncio.sleep(0.005)

    def command(self, cmd: int, param1: float, to: tuple[str, int] | None = None) -> bytes:
        msg = self.mav.command_long_encode(1, 1, cmd, 0, param1, *([math.nan] * 6))
        frame = bytes(msg.pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) % 256
        target = to or self.vehicle
        assert target is not None
        self.sock.sendto(frame, target)
        return frame

    async def sync(self) -> None:
        """A signed request and its ACK: the vehicle handled every frame sent before it."""
        self.command(
            mavlink.MAV_CMD_REQUEST_MESSAGE, float(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        )
        await self.wait_for("COMMAND_ACK", mavlink.MAV_CMD_REQUEST_MESSAGE)

    def acks(self, cmd: int) -> int:
        return sum(m.get_type() == "COMMAND_ACK" and m.command == cmd for m in self.seen)


def test_a_captured_arm_replayed_to_the_vehicles_other_socket_or_a_restarted_simulator_is_ignored(
    tmp_path: Path, seed: int
) -> None:
    rng = np.random.default_rng(seed)
    port, gcs_port = free_udp_port(), free_udp_port()
    key = rng.bytes(KEY_BYTES)
    base = sim_setup.example_sim_config(n_vehicles=1, base_port=port, gcs_port=gcs_port)
    cfg = dataclasses.replace(base, signing_key=key)
    state = tmp_path / "signing"

    async def scenario() -> dict[str, object]:
        # The offboard link and the GCS link: two ground stations, two streams (link ids).
        peer, gcs = Peer(port, key), Peer(gcs_port, key, link_id=2)
        out: dict[str, object] = {}
        try:
            async with FleetSimulator(
                cfg, clock=ScaledClock(1.0), rng=rng, signing_state=state
            ) as sim:
                await peer.wait_for("HEARTBEAT")
                await gcs.wait_for("HEARTBEAT")
                captured = peer.command(ARM, 1.0)
                assert (
                    await peer.wait_for("COMMAND_ACK", ARM)
                ).result == mavlink.MAV_RESULT_ACCEPTED
                assert sim.truth(1).armed
                peer.command(ARM, 0.0)
                await peer.wait_for("COMMAND_ACK", ARM)
                acks = gcs.acks(ARM) + peer.acks(ARM)
                gcs.sock.sendto(captured, gcs.vehicle)  # the GCS-link socket of the same vehicle
                peer.sock.sendto(captured, peer.vehicle)  # and the offboard socket again
                await gcs.sync()
                await peer.sync()
                assert sim.signing_stats is not None
                out["other socket"] = (sim.truth(1).armed, gcs.acks(ARM) + peer.acks(ARM) - acks)
                out["drops"] = dict(sim.signing_stats.drops)
            # A clean exit; the restarted simulator reads the state and refuses the capture.
            async with FleetSimulator(
                cfg, clock=ScaledClock(1.0), rng=rng, signing_state=state
            ) as sim:
                await peer.wait_for("HEARTBEAT")
                acks = peer.acks(ARM)
                peer.sock.sendto(captured, peer.vehicle)
                await peer.sync()
                assert sim.signing_stats is not None
                out["restarted"] = (sim.truth(1).armed, peer.acks(ARM) - acks)
                out["restarted drops"] = sim.signing_stats.drops["replayed"]
                peer.command(ARM, 1.0)  # a fresh, genuine ARM is obeyed
                out["fresh"] = (await peer.wait_for("COMMAND_ACK", ARM)).result
                out["fresh armed"] = sim.truth(1).armed
        finally:
            peer.close()
            gcs.close()
        return out

    out = asyncio.run(scenario())
    assert out["other socket"] == (False, 0)
    drops = out["drops"]
    assert isinstance(drops, dict) and drops["replayed"] == 2 and drops["bad_signature"] == 0
    assert out["restarted"] == (False, 0) and out["restarted drops"] == 1
    assert out["fresh"] == mavlink.MAV_RESULT_ACCEPTED and out["fresh armed"]


@pytest.mark.slow
def test_a_captured_arm_is_ignored_by_ecfleet_sim_killed_and_restarted_within_a_minute(
    tmp_path: Path, seed: int
) -> None:
    """SIGKILL leaves no clean exit: the stored reservation still refuses every earlier frame."""
    port = free_udp_port()
    key_file = tmp_path / "fleet.key"
    key = create_key_file(key_file)
    argv = [
        sys.executable, "-m", "ecfleet.missions.cli", "sim", "--vehicles", "1",
        "--base-port", str(port), "--gcs-port", "0", "--seed", str(seed),
        "--signing-key", str(key_file), "--signing-state", str(tmp_path / "state"),
    ]  # fmt: skip

    def start() -> subprocess.Popen[bytes]:
        return subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)

    async def armed(peer: Peer) -> bool:
        beat = await peer.wait_for("HEARTBEAT")
        return bool(beat.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    async def scenario() -> dict[str, object]:
        peer = Peer(port, key)
        out: dict[str, object] = {}
        proc = start()
        try:
            await peer.wait_for("HEARTBEAT")
            captured = [peer.command(ARM, 1.0)]
            assert (await peer.wait_for("COMMAND_ACK", ARM)).result == mavlink.MAV_RESULT_ACCEPTED
            captured.append(peer.command(ARM, 0.0))
            await peer.wait_for("COMMAND_ACK", ARM)
            captured.append(peer.command(ARM, 1.0))  # the last frame accepted before the kill
            await peer.wait_for("COMMAND_ACK", ARM)
            assert await armed(peer)
            proc.send_signal(signal.SIGKILL)
            proc.wait(timeout=WAIT)
            killed = time.monotonic()
            proc = start()
            await peer.wait_for("HEARTBEAT")  # the new process (a new ephemeral port)
            acks = peer.acks(ARM)
            for frame in captured:
                peer.sock.sendto(frame, peer.vehicle)
            await peer.sync()
            out["replayed"] = (await armed(peer), peer.acks(ARM) - acks)
            out["within"] = time.monotonic() - killed
            peer.command(ARM, 1.0)
            out["fresh"] = (await peer.wait_for("COMMAND_ACK", ARM)).result
            out["fresh armed"] = await armed(peer)
        finally:
            peer.close()
            proc.send_signal(signal.SIGTERM)
            _, err = proc.communicate(timeout=WAIT)
        out["stderr"] = err.decode()
        return out

    out = asyncio.run(scenario())
    assert out["replayed"] == (False, 0), out
    assert isinstance(out["within"], float) and out["within"] < 60.0
    assert out["fresh"] == mavlink.MAV_RESULT_ACCEPTED and out["fresh armed"]
    assert "Traceback" not in str(out["stderr"])
    assert os.listdir(tmp_path / "state") == [f"{key_fingerprint(key)}-1.json"]
