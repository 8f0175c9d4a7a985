"""MAVLink 2 message signing: frames, timestamps and replay, key files, and pymavlink on both sides.

pymavlink's own signing (the dialect's ``MAVLink.signing``, which ``mavutil``'s ``setup_signing``
configures) is the independent peer. It is driven here through the MAVLink 2 dialect module on a
plain UDP socket, so no test depends on the process-global ``MAVLINK20`` switch of ``mavutil``.
"""

from __future__ import annotations

import asyncio
import dataclasses
import json
import math
import os
import re
import socket
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from ecfleet.fleet.gcs.link import Fleet
from ecfleet.fleet.mavlink import virtual_time
from ecfleet.fleet.mavlink.clock import ScaledClock
from ecfleet.fleet.mavlink.codec import MavlinkCodec, Message, mavlink
from ecfleet.fleet.mavlink.errors import LinkTimeout
from ecfleet.fleet.mavlink.memnet import MemoryNetwork
from ecfleet.fleet.mavlink.signing import (
    EPOCH_2015,
    KEY_BYTES,
    NEW_STREAM_WINDOW,
    MessageSigning,
    SigningKeyError,
    create_key_file,
    load_signing_key,
    timestamp_of,
)
from ecfleet.fleet.sim.simulator import FleetSimulator
from ecfleet.logs.reader import MissionLogReader
from ecfleet.missions.cli import main
from ecfleet.missions.cli.exits import exit_code
from ecfleet.missions.examples import example_path
from ecfleet.missions.files.config import load_mission
from ecfleet.missions.run import sim_setup

from support.fleet import fleet_config
from support.harness import fly, short_mission
from support.ports import free_udp_port

WAIT = 20.0  # real seconds, bound of every UDP wait (never reached when things work)
NOW = 1.8e9  # a fixed Unix time for the frame tests (2027)
GCS = (245, 190)


class WallClock:
    """A settable Unix clock for the sans-I/O tests."""

    def __init__(self, t: float = NOW) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def heartbeat() -> Message:
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 1, 0, mavlink.MAV_STATE_ACTIVE, 3
    )


def pair(
    rng: np.random.Generator, link_id: int = 0, receiver_key: bytes | None = None
) -> tuple[MavlinkCodec, MavlinkCodec, WallClock, WallClock]:
    """A signed sender (system 1) and a signed receiver, each on its own settable wall clock."""
    key = rng.bytes(KEY_BYTES)
    tx_clock, rx_clock = WallClock(), WallClock()
    tx = MavlinkCodec(1, 1, MessageSigning(key, tx_clock).link(link_id))
    rx_signing = MessageSigning(receiver_key or key, rx_clock)
    rx = MavlinkCodec(*GCS, rx_signing.link(0))
    return tx, rx, tx_clock, rx_clock


def drops(codec: MavlinkCodec) -> dict[str, int]:
    assert codec.signing is not None
    return codec.signing.signing.stats.drops


# ------------------------------------------------------------------ frames
def test_signed_frames_round_trip_and_carry_link_id_and_timestamp(rng: np.random.Generator) -> None:
    tx, rx, _, _ = pair(rng, link_id=7)
    frames = [tx.encode(heartbeat()) for _ in range(3)]
    got = [m for f in frames for m in rx.feed_datagram(f)]
    assert [m.get_type() for m in got] == ["HEARTBEAT"] * 3
    assert all(f[2] & 0x01 and f[-13] == 7 for f in frames)
    stamps = [int.from_bytes(f[-12:-6], "little") for f in frames]
    assert stamps[0] == timestamp_of(NOW) and stamps == sorted(set(stamps))  # strictly increasing
    assert rx.stats.messages_in == 3 and sum(drops(rx).values()) == 0


def test_any_altered_signature_byte_or_wrong_key_is_dropped_and_counted(
    rng: np.random.Generator,
) -> None:
    tx, rx, _, _ = pair(rng)
    frame = tx.encode(heartbeat())
    for i in range(len(frame) - 13, len(frame)):  # link id, timestamp, signature: not under the CRC
        bad = bytearray(frame)
        bad[i] ^= int(rng.integers(1, 256))
        assert rx.feed_datagram(bytes(bad)) == []
    assert drops(rx)["bad_signature"] == 13
    other, rx2, _, _ = pair(rng, receiver_key=rng.bytes(KEY_BYTES))
    assert rx2.feed_datagram(other.encode(heartbeat())) == []
    assert drops(rx2)["bad_signature"] == 1
    assert rx.feed_datagram(frame) != []  # the original still passes: nothing was recorded


def test_payload_altered_with_a_valid_crc_fails_the_signature(rng: np.random.Generator) -> None:
    tx, rx, _, _ = pair(rng)
    frame = bytearray(tx.encode(heartbeat()))
    frame[10] ^= 0x40  # first payload byte (custom_mode)
    end = 10 + frame[1]
    crc = mavlink.x25crc(frame[1:end])
    crc.accumulate(bytes([mavlink.MAVLink_heartbeat_message.crc_extra]))
    frame[end : end + 2] = crc.crc.to_bytes(2, "little")
    assert rx.feed_datagram(bytes(frame)) == []
    assert drops(rx)["bad_signature"] == 1 and rx.stats.bad_frames == 0


def test_unsigned_mavlink2_and_mavlink1_frames_are_dropped_and_counted(
    rng: np.random.Generator,
) -> None:
    _, rx, _, _ = pair(rng)
    plain = MavlinkCodec(1, 1)
    v1 = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    assert rx.feed_datagram(plain.encode(heartbeat())) == []
    assert rx.feed_datagram(heartbeat().pack(v1, force_mavlink1=True)) == []
    assert drops(rx)["unsigned"] == 2 and rx.stats.rejected == 2 and rx.stats.messages_in == 0


def test_replayed_and_reordered_frames_are_dropped(rng: np.random.Generator) -> None:
    tx, rx, _, _ = pair(rng)
    first, second = tx.encode(heartbeat()), tx.encode(heartbeat())
    assert rx.feed_datagram(second) != []
    assert rx.feed_datagram(second) == []  # the same frame again
    assert rx.feed_datagram(first) == []  # older than the newest of its stream
    assert drops(rx)["replayed"] == 2


def test_streams_are_per_system_component_and_link(rng: np.random.Generator) -> None:
    key = rng.bytes(KEY_BYTES)
    sender = MessageSigning(key, WallClock())
    rx = MavlinkCodec(*GCS, MessageSigning(key, WallClock()).link(0))
    early = {
        "link 0": MavlinkCodec(1, 1, sender.link(0)).encode(heartbeat()),
        "link 1": MavlinkCodec(1, 1, sender.link(1)).encode(heartbeat()),
        "component 2": MavlinkCodec(1, 2, sender.link(0)).encode(heartbeat()),
        "system 2": MavlinkCodec(2, 1, sender.link(0)).encode(heartbeat()),
    }
    latest = MavlinkCodec(1, 1, sender.link(0)).encode(heartbeat())
    assert rx.feed_datagram(latest) != []
    accepted = [name for name, frame in early.items() if rx.feed_datagram(frame)]
    assert accepted == ["link 1", "component 2", "system 2"]  # older, but each a stream of its own
    assert drops(rx)["replayed"] == 1


def test_a_new_stream_must_be_within_one_minute_of_the_receiver(rng: np.random.Generator) -> None:
    tx, rx, tx_clock, rx_clock = pair(rng)
    tx_clock.t = NOW - 61.0
    assert rx.feed_datagram(tx.encode(heartbeat())) == []
    assert drops(rx)["stale_stream"] == 1
    tx2, rx2, tx2_clock, _ = pair(rng)
    tx2_clock.t = NOW - 59.0
    assert rx2.feed_datagram(tx2.encode(heartbeat())) != []
    # Once known, the stream is judged on its own timestamps, not on the window.
    rx_clock.t = NOW + 3600.0
    assert rx2.feed_datagram(tx2.encode(heartbeat())) != []
    assert NEW_STREAM_WINDOW == 60 * 100_000


def test_a_forged_future_timestamp_cannot_block_a_real_stream(rng: np.random.Generator) -> None:
    tx, rx, _, _ = pair(rng)
    frame = bytearray(tx.encode(heartbeat()))
    frame[-12:-6] = (2**48 - 1).to_bytes(6, "little")  # far future, signature now wrong
    assert rx.feed_datagram(bytes(frame)) == []
    assert rx.feed_datagram(tx.encode(heartbeat())) != []


def test_local_timestamp_is_monotonic_and_follows_accepted_ones(rng: np.random.Generator) -> None:
    key = rng.bytes(KEY_BYTES)
    clock = WallClock()
    ours = MessageSigning(key, clock)
    stamps = [ours.next_timestamp()]
    clock.t -= 3600.0  # the wall clock steps back an hour
    stamps.append(ours.next_timestamp())
    assert stamps[1] == stamps[0] + 1
    ahead = MavlinkCodec(9, 1, MessageSigning(key, WallClock(NOW + 3600.0)).link(0))
    frame = ahead.encode(heartbeat())
    assert MavlinkCodec(*GCS, ours.link(0)).feed_datagram(frame) != []
    assert ours.next_timestamp() > int.from_bytes(frame[-12:-6], "little")
    assert timestamp_of(EPOCH_2015) == 0 and timestamp_of(EPOCH_2015 + 1.0) == 100_000


def test_fuzzed_bytes_never_raise_from_a_signed_codec(rng: np.random.Generator) -> None:
    tx, rx, _, _ = pair(rng)
    frame = tx.encode(heartbeat())
    for _ in range(300):
        data = bytearray(frame)
        for i in rng.integers(0, len(data), size=int(rng.integers(1, 4))):
            data[i] = int(rng.integers(256))
        rx.feed_datagram(bytes(data[: int(rng.integers(1, len(data) + 1))]))
    assert rx.stats.messages_in <= 1


# ------------------------------------------------------------------ key files
def key_file(tmp_path: Path, text: str, mode: int = 0o600, name: str = "k.key") -> Path:
    path = tmp_path / name
    path.write_text(text)
    path.chmod(mode)
    return path


def test_key_files_load_with_or_without_a_newline(tmp_path: Path, rng: np.random.Generator) -> None:
    key = rng.bytes(KEY_BYTES)
    assert load_signing_key(key_file(tmp_path, key.hex(), name="a")) == key
    assert load_signing_key(key_file(tmp_path, key.hex().upper() + "\n", name="b")) == key
    fresh = tmp_path / "fresh.key"
    made = create_key_file(fresh)
    assert fresh.stat().st_mode & 0o777 == 0o600 and load_signing_key(fresh) == made


@pytest.mark.parametrize(
    ("text", "mode", "expected"),
    [
        ("ab" * 32, 0o644, "chmod 600"),
        ("ab" * 32, 0o640, "chmod 600"),
        ("ab" * 31, 0o600, "found 62 characters"),
        ("ab" * 32 + "\n\n", 0o600, "found 65 characters"),
        ("zz" + "ab" * 31, 0o600, "not hex at position 1"),
        ("", 0o600, "found 0 characters"),
        ("ab" * 2048, 0o600, "found 4096 characters"),
        ("ab" * 2048 + "a", 0o600, "is 4097 bytes; a key file holds 64 hex characters"),
        ("0" * (1 << 20), 0o600, "is 1048576 bytes; a key file holds 64 hex characters"),
    ],
)
def test_bad_key_files_are_one_line_errors(
    tmp_path: Path, text: str, mode: int, expected: str
) -> None:
    path = key_file(tmp_path, text, mode)
    with pytest.raises(SigningKeyError) as info:
        load_signing_key(path)
    message = str(info.value)
    assert expected in message and str(path) in message and "\n" not in message
    assert exit_code(info.value) == 2


def test_missing_key_file_and_directory_are_one_line_errors(tmp_path: Path) -> None:
    for path, expected in ((tmp_path / "nope.key", "does not exist"), (tmp_path, "")):
        with pytest.raises(SigningKeyError) as info:
            load_signing_key(path)
        assert str(path) in str(info.value) and expected in str(info.value)


def test_cli_key_errors_are_one_line_with_a_nonzero_exit(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    loose = key_file(tmp_path, "ab" * 32, 0o644)
    mission = tmp_path / "m.toml"
    mission.write_text(example_path("paper.toml").read_text())
    commands = [
        ["sim", "--vehicles", "1", "--signing-key", str(loose)],
        ["mission", "run", str(mission), "--out", str(tmp_path / "o"), "--signing-key", str(loose)],
        ["sim", "--vehicles", "1", "--signing-key", str(tmp_path / "missing.key")],
        ["demo", "--out", str(tmp_path / "d"), "--signing-key", str(loose)],
    ]
    for argv in commands:
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith("ecfleet: error: signing key file"), err
    assert f"chmod 600 {loose}" in err
    assert not (tmp_path / "o" / "mission.mcap").exists()  # nothing written before the key check


def test_link_table_resolves_the_key_next_to_the_mission_file(tmp_path: Path) -> None:
    (tmp_path / "keys").mkdir()
    key = key_file(tmp_path / "keys", "cd" * 32, name="fleet.key")
    mission = tmp_path / "m.toml"
    text = example_path("paper.toml").read_text()
    mission.write_text(text + '\n[link]\nsigning_key = "keys/fleet.key"\n')
    spec = load_mission(mission)
    assert spec.link.signing_key == str(key) and spec.link.load_key() == bytes.fromhex("cd" * 32)
    assert spec.to_dict()["link"] == {"signing_key": str(key)}  # the path is logged, never the key
    assert "link" not in load_mission(example_path("paper.toml")).to_dict()
    for bad, field in (("signing_key = 3", "link.signing_key"), ('key = "x"', "link.key")):
        mission.write_text(text + f"\n[link]\n{bad}\n")
        with pytest.raises(ValueError, match=field):
            load_mission(mission)


# ------------------------------------------------------------------ pymavlink over UDP
class SignedPeer:
    """A pymavlink ground station on a UDP socket, its MAVLink object set up like ``setup_signing``."""

    def __init__(self, port: int, key: bytes | None, link_id: int = 1) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.setblocking(False)
        self.mav = self.new_mav(key, link_id)
        self.seen: list[Message] = []
        self.vehicle: tuple[str, int] | None = None

    @staticmethod
    def new_mav(key: bytes | None, link_id: int = 1) -> mavlink.MAVLink:
        mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        if key is not None:
            mav.signing.secret_key = key
            mav.signing.sign_outgoing = True
            mav.signing.link_id = link_id
            mav.signing.timestamp = timestamp_of(time.time())
        return mav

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

    async def wait_for(self, pred: Callable[[Message], bool]) -> Message:
        """The first message from now on satisfying ``pred``."""
        start = len(self.seen)
        async with asyncio.timeout(WAIT):
            while True:
                self.drain()
                for msg in self.seen[start:]:
                    if pred(msg):
                        return msg
                start = len(self.seen)
                await asyncio.sleep(0.005)

    def command(self, cmd: int, param1: float, mav: mavlink.MAVLink | None = None) -> bytes:
        """Send COMMAND_LONG ``cmd`` to vehicle 1 packed by ``mav`` (default: ours); return the frame."""
        mav = mav or self.mav
        msg = mav.command_long_encode(1, 1, cmd, 0, param1, *([math.nan] * 6))
        frame = msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        return self.send(frame)

    def send(self, frame: bytes) -> bytes:
        assert self.vehicle is not None
        self.sock.sendto(frame, self.vehicle)
        return frame

    async def ack(self, cmd: int) -> Message:
        return await self.wait_for(lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd)

    async def sync(self) -> None:
        """A signed request and its ACK: the vehicle has handled every packet sent before it."""
        self.command(
            mavlink.MAV_CMD_REQUEST_MESSAGE, float(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        )
        await self.ack(mavlink.MAV_CMD_REQUEST_MESSAGE)

    def acks(self, cmd: int) -> int:
        return sum(m.get_type() == "COMMAND_ACK" and m.command == cmd for m in self.seen)


def test_pymavlink_signing_interoperates_with_the_simulator_both_ways(
    rng: np.random.Generator,
) -> None:
    port = free_udp_port()
    key = rng.bytes(KEY_BYTES)
    base = sim_setup.example_sim_config(n_vehicles=1, base_port=port)
    cfg = dataclasses.replace(base, signing_key=key)
    arm = mavlink.MAV_CMD_COMPONENT_ARM_DISARM

    async def scenario() -> dict[str, tuple[bool, int, dict[str, int]]]:
        peer = SignedPeer(port, key)
        out = {}
        try:
            async with FleetSimulator(cfg, clock=ScaledClock(1.0), rng=rng) as sim:
                beat = await peer.wait_for(lambda m: m.get_type() == "HEARTBEAT")
                stats = sim.signing_stats
                assert stats is not None

                def state() -> tuple[bool, int, dict[str, int]]:
                    return sim.truth(1).armed, peer.acks(arm), dict(stats.drops)

                peer.command(arm, 1.0, SignedPeer.new_mav(None))
                await peer.sync()
                out["unsigned"] = state()
                peer.command(arm, 1.0, SignedPeer.new_mav(rng.bytes(KEY_BYTES)))
                await peer.sync()
                out["wrong key"] = state()
                signed_arm = peer.command(arm, 1.0)
                assert (await peer.ack(arm)).result == mavlink.MAV_RESULT_ACCEPTED
                out["signed"] = state()
                peer.command(arm, 0.0)
                await peer.ack(arm)
                peer.send(signed_arm)  # a captured, correctly signed ARM, sent again
                await peer.sync()
                out["replayed"] = state()
            signing = peer.mav.signing
            out["peer"] = (beat.get_signed(), signing.goodsig_count, {"bad": signing.badsig_count})
        finally:
            peer.close()
        return out

    out = asyncio.run(scenario())
    beat_signed, good, bad = out["peer"]
    assert beat_signed and good > 0 and bad == {"bad": 0}  # pymavlink accepts all the sim signs
    zero = {"unsigned": 0, "bad_signature": 0, "replayed": 0, "stale_stream": 0}
    assert out["unsigned"] == (False, 0, zero | {"unsigned": 1})
    assert out["wrong key"] == (False, 0, zero | {"unsigned": 1, "bad_signature": 1})
    assert out["signed"] == (True, 1, zero | {"unsigned": 1, "bad_signature": 1})
    drops = zero | {"unsigned": 1, "bad_signature": 1, "replayed": 1}
    assert out["replayed"] == (False, 2, drops)  # the replay neither armed it nor got an ACK


MAVUTIL_PEER = """
import json, sys
from pymavlink import mavutil
port, key = int(sys.argv[1]), bytes.fromhex(sys.argv[2])
conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)
conn.setup_signing(key, sign_outgoing=True)
beat = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=20)
conn.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=20)
print(json.dumps({"wire": conn.WIRE_PROTOCOL_VERSION, "signed": beat.get_signed(),
                  "bad": conn.mav.signing.badsig_count, "ack": ack.result}))
"""


@pytest.mark.slow  # a pymavlink child process over real UDP
def test_a_mavutil_connection_with_setup_signing_arms_the_simulator(
    rng: np.random.Generator,
) -> None:
    port = free_udp_port()
    key = rng.bytes(KEY_BYTES)
    base = sim_setup.example_sim_config(n_vehicles=1, base_port=port)
    cfg = dataclasses.replace(base, signing_key=key)

    async def scenario() -> tuple[bytes, bool]:
        # mavutil speaks MAVLink 2 only with MAVLINK20 set before its import: a process of its own.
        env = {**os.environ, "MAVLINK20": "1"}
        async with FleetSimulator(cfg, clock=ScaledClock(1.0), rng=rng) as sim:
            proc = await asyncio.create_subprocess_exec(
                sys.executable,
                "-c",
                MAVUTIL_PEER,
                str(port),
                key.hex(),
                env=env,
                stdout=asyncio.subprocess.PIPE,
            )
            async with asyncio.timeout(60.0):
                out, _ = await proc.communicate()
            return out, sim.truth(1).armed

    out, armed = asyncio.run(scenario())
    result = json.loads(out)
    assert result == {"wire": "2.0", "signed": True, "bad": 0, "ack": mavlink.MAV_RESULT_ACCEPTED}
    assert armed


# ------------------------------------------------------------------ fleet and mission in memory
def test_a_fleet_with_another_key_or_none_is_not_obeyed_and_counts_why(seed: int) -> None:
    rng = np.random.default_rng(seed)
    cfg = dataclasses.replace(
        sim_setup.example_sim_config(n_vehicles=2), signing_key=rng.bytes(KEY_BYTES)
    )

    async def scenario(fleet_key: bytes | None) -> dict[str, object]:
        net = MemoryNetwork()
        config = fleet_config(cfg, command_retries=2, signing_key=fleet_key)
        clock = ScaledClock(1.0)
        out: dict[str, object] = {}
        async with (
            Fleet(config, clock, bind=net.bind) as fleet,
            FleetSimulator(cfg, clock=clock, rng=rng, bind=net.bind) as sim,
        ):
            steps = {"connect": lambda: fleet.wait_connected(5.0), "arm": lambda: fleet.arm(1)}
            for step, action in steps.items():
                try:
                    await action()
                    out[step] = True
                except LinkTimeout as exc:
                    out[step] = False
                    out["error"] = str(exc)
                    break
            assert sim.signing_stats is not None
            out |= {"fleet": dict(fleet.stats.dropped), "sim": dict(sim.signing_stats.drops)}
            out["armed"] = sim.truth(1).armed
        return out

    wrong = virtual_time.run(scenario(rng.bytes(KEY_BYTES)))
    assert wrong["connect"] is False and not wrong["armed"]
    fleet_drops = wrong["fleet"]
    assert isinstance(fleet_drops, dict) and fleet_drops["bad_signature"] > 0
    assert fleet_drops["undiscovered"] == 0  # dropped before the trust boundary saw them
    # The pre-flight error says why nothing was heard.
    assert str(wrong["error"]).endswith("check that the vehicles use the same signing key")
    assert re.search(
        r"; [1-9]\d* packets failed the signature check and 0 were", str(wrong["error"])
    )
    # Without a key the fleet reads the signed telemetry (MAVLink lets it), but is not obeyed.
    unkeyed = virtual_time.run(scenario(None))
    assert unkeyed["connect"] is True and unkeyed["arm"] is False and not unkeyed["armed"]
    sim_drops = unkeyed["sim"]
    assert isinstance(sim_drops, dict) and sim_drops["unsigned"] > 0


@pytest.mark.slow  # a whole signed mission
def test_signed_mission_against_a_signed_simulator_completes(tmp_path: Path, seed: int) -> None:
    key_path = tmp_path / "fleet.key"
    key = create_key_file(key_path)
    spec = load_mission(
        example_path("paper.toml"), short_mission() | {"link": {"signing_key": str(key_path)}}
    )
    cfg = dataclasses.replace(sim_setup.sim_config(spec), signing_key=key)

    async def intruder(sim: FleetSimulator, net: MemoryNetwork) -> None:
        """Unsigned heartbeats and readings claiming vehicle 1, to the fleet's port, every second."""
        link = await net.bind(cfg.host, 0)
        codec = MavlinkCodec(1, 1)
        reading = mavlink.MAVLink_named_value_float_message(0, b"FIELD", 1e3)
        while True:
            for msg in (heartbeat(), reading):
                link.send(codec.encode(msg), (cfg.host, cfg.vehicles[0].port))
            await asyncio.sleep(1.0)

    flight = fly(
        spec, tmp_path / "out", seed, cfg=cfg, side=intruder, sim_seed=seed, reference=None
    )
    assert flight.error is None, flight.error
    summary, stats = flight.summary, flight.sim.signing_stats
    assert stats is not None
    sim_drops, accepted = dict(stats.drops), stats.accepted
    assert summary["completed"] and summary["error"] is None
    assert not summary["vehicles_lost"] and not summary["vehicles_not_down"]
    assert sum(sim_drops.values()) == 0 and accepted > 100  # the mission's commands, all signed
    with MissionLogReader(Path(str(summary["log_path"]))) as reader:
        events = [m.data for m in reader.messages("/events") if m.data["name"] == "signing_drops"]
    assert events and "unsigned" in events[0]["message"]
    assert summary["packets_dropped"]["unsigned"] > 0  # the intruder's packets, in the summary
    os.remove(key_path)


def test_an_unsigned_mission_against_a_signed_simulator_says_why_and_launched_nothing(
    tmp_path: Path, seed: int
) -> None:
    spec = load_mission(example_path("paper.toml"), {"vehicles": {"count": 2}})
    cfg = dataclasses.replace(
        sim_setup.sim_config(spec), signing_key=np.random.default_rng(seed).bytes(KEY_BYTES)
    )
    flight = fly(spec, tmp_path / "out", seed, cfg=cfg, tick=None, sim_seed=seed, reference=None)
    error = flight.error
    assert error is not None and "only 0 vehicles left" in str(error)
    assert "were signed (MAVLink 2 signing) and this link is not" in str(error)
    assert "--signing-key" in str(error)
    summary = flight.summary
    assert isinstance(summary, dict)
    assert all(st["launched"] is False for st in summary["vehicles"].values())
    assert summary["vehicles_not_down"] == []  # never armed: nothing to bring down
