"""The live Foxglove view: a real WebSocket client beside a mission, compared with the MCAP log it writes."""

from __future__ import annotations

import contextlib
import json
import re
import socket
import struct
import threading
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from ecfleet.errors import ParameterError
from ecfleet.logs.live import DEFAULT_PORT, LAYOUT_PATH, LivePortInUse, LiveView
from ecfleet.logs.schemas import SCHEMAS, validate
from ecfleet.logs.topics import AREA_GEOJSON, ESTIMATE, ITERATION, expected_schema
from ecfleet.logs.writer import MissionLog
from ecfleet.missions.cli import build_parser, main
from ecfleet.missions.ec.reference import best_known
from ecfleet.missions.examples import example_path
from ecfleet.missions.files.config import load_mission
from ecfleet.missions.run import inmemory
from ecfleet.records import Reading

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
START = 1_700_000_000_000_000_000
UNKNOWN = re.compile(r"Unknown channel ID: ([0-9]+)")
WAIT_S = 30.0  # bound of every wait for the client (never reached on success)


class FoxgloveClient(threading.Thread):
    """A Foxglove WebSocket client that subscribes to every advertised channel and keeps what it gets.

    Only the ``websockets`` package and the protocol's frames: text ``serverInfo`` /
    ``advertise``, client ``subscribe``, binary opcode 0x01 (subscription id uint32 LE,
    log time uint64 LE, payload).
    """

    def __init__(self, url: str, subprotocols: list[str] = SUBPROTOCOLS) -> None:
        super().__init__(name="foxglove-test-client")
        self.url = url
        self.offered = subprotocols
        self.subprotocol: str | None = None
        self.server_info: dict[str, Any] | None = None
        self.close_code: int | None = None
        self.channels: dict[int, dict[str, Any]] = {}  # channel id -> advertised channel
        self.received: dict[str, list[tuple[int, bytes]]] = {}  # topic -> (log time, payload)
        self.connected = threading.Event()
        self.changed = threading.Condition()
        self.error: BaseException | None = None

    def run(self) -> None:
        try:
            with connect(
                self.url, subprotocols=self.offered, open_timeout=WAIT_S, max_size=None
            ) as ws:
                self.subprotocol = ws.subprotocol
                try:
                    for frame in ws:  # ends on the server's close frame
                        self._handle(ws, frame)
                finally:
                    self.close_code = ws.close_code
        except ConnectionClosed:
            pass  # the server dropped the connection: close_code says how
        except BaseException as exc:  # reported by the test
            self.error = exc
        finally:
            self.connected.set()

    def _handle(self, ws: Any, frame: str | bytes) -> None:
        if isinstance(frame, str):
            op = json.loads(frame)
            if op["op"] == "serverInfo":
                self.server_info = op
                self.connected.set()
            elif op["op"] == "advertise":
                for ch in op["channels"]:
                    self.channels[ch["id"]] = ch
                self._subscribe(ws, [ch["id"] for ch in op["channels"]])
            elif op["op"] == "status" and (unknown := UNKNOWN.fullmatch(op["message"])):
                # foxglove-sdk 0.30 can reject a subscribe sent the instant a channel is
                # advertised (its per-client channel map is not updated yet): ask again.
                self._subscribe(ws, [int(unknown.group(1))])
            return
        assert frame[0] == 0x01, f"unexpected binary opcode {frame[0]}"
        sub, log_time = struct.unpack_from("<IQ", frame, 1)
        with self.changed:
            topic = self.channels[sub]["topic"]
            self.received.setdefault(topic, []).append((log_time, bytes(frame[13:])))
            self.changed.notify_all()

    @staticmethod
    def _subscribe(ws: Any, channel_ids: list[int]) -> None:
        subs = [{"id": cid, "channelId": cid} for cid in channel_ids]
        ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def wait_for(self, topics: list[str]) -> None:
        """Wait (bounded) until a message of every topic in ``topics`` has arrived."""
        with self.changed:
            self.changed.wait_for(lambda: all(t in self.received for t in topics), WAIT_S)


def logged(
    path: Path,
) -> tuple[dict[str, tuple[str, str, str, str]], dict[str, set[tuple[int, bytes]]]]:
    """Channels (topic -> encoding, schema name, schema encoding, schema text) and payloads of an MCAP file."""
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        channels = {
            c.topic: (
                c.message_encoding,
                summary.schemas[c.schema_id].name,
                summary.schemas[c.schema_id].encoding,
                summary.schemas[c.schema_id].data.decode(),
            )
            for c in summary.channels.values()
        }
        payloads: dict[str, set[tuple[int, bytes]]] = {}
        for _, channel, message in reader.iter_messages(log_time_order=False):
            payloads.setdefault(channel.topic, set()).add((message.log_time, message.data))
    return channels, payloads


def fly_in_memory(out: Path, seed: int) -> dict[str, Any]:
    """The shipped example with 2 vehicles, flown in memory on virtual time; returns the summary."""
    spec = load_mission(
        example_path("paper.toml"),
        {"vehicles": {"count": 2}, "planner": {"name": "maxvar", "max_iterations": 5}},
    )
    return inmemory.fly_in_memory(spec, out, seed, reference=best_known).summary


def test_a_client_sees_the_logs_topics_and_schemas_and_receives_them_during_the_mission(
    tmp_path: Path, seed: int
) -> None:
    with LiveView(port=0) as view:
        client = FoxgloveClient(view.url)
        client.start()
        assert client.connected.wait(WAIT_S) and client.error is None
        summary = fly_in_memory(tmp_path / "out", seed)
        wanted = ["/ec/iteration", "/ec/estimate", "/vehicle/1/fix"]
        client.wait_for(wanted)
    client.join(WAIT_S)
    assert client.error is None and not client.is_alive()
    assert client.subprotocol in SUBPROTOCOLS

    channels, payloads = logged(Path(summary["log_path"]))
    advertised = {
        ch["topic"]: (ch["encoding"], ch["schemaName"], ch["schemaEncoding"], ch["schema"])
        for ch in client.channels.values()
    }
    assert advertised == channels  # the same topics with byte-identical schemas
    assert channels["/vehicle/1/fix"][1] == "foxglove.LocationFix"
    for topic in wanted:
        assert client.received.get(topic), f"no live message on {topic}"
    for topic, got in client.received.items():
        # every live message is a logged one, with the same log time and payload bytes
        assert set(got) <= payloads[topic], topic
    iterations = [json.loads(d)["k"] for _, d in client.received["/ec/iteration"]]
    assert iterations == sorted(iterations) and set(iterations) <= set(range(1, 6))


def test_every_logged_message_is_served_or_counted_as_dropped(tmp_path: Path) -> None:
    n = 3000
    with (
        LiveView(port=0, queue_size=16) as view,
        MissionLog(tmp_path / "m.mcap", {"test": "live"}, START, queue_size=n + 1) as log,
    ):
        for i in range(n):
            log.reading(Reading(1 + i % 3, 0.01 * i, 10 * i, 0.1 * i, 1.0, 2.0, -10.0))
    assert view.published + view.dropped == n
    _, payloads = logged(tmp_path / "m.mcap")
    assert (
        len(payloads["/readings"]) == n
    )  # the log keeps every message whatever the live view does


def test_a_taken_port_is_one_line_and_exit_2_before_any_vehicle_is_contacted(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        with pytest.raises(LivePortInUse, match=f"--live: cannot serve on TCP 127.0.0.1:{port}"):
            LiveView(port).__enter__()
        out = tmp_path / "out"
        code = main(
            [
                "mission",
                "run",
                str(example_path("paper.toml")),
                "--out",
                str(out),
                "--live",
                str(port),
            ]
        )
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and err[0].startswith("ecfleet: error: --live: cannot serve on TCP")
    assert not list(out.glob("mission.mcap*"))  # nothing flown, nothing logged


def test_live_flag_defaults_to_the_foxglove_port() -> None:
    parser = build_parser()
    assert parser.parse_args(["demo"]).live is None
    assert parser.parse_args(["demo", "--live"]).live == DEFAULT_PORT == 8765
    assert parser.parse_args(["mission", "run", "f.toml", "--live", "9000"]).live == 9000
    with pytest.raises(ParameterError, match="'port' parameter of LiveView"):
        LiveView(70000)


def _leaves(node: str | dict[str, Any]) -> list[str]:
    return [node] if isinstance(node, str) else _leaves(node["first"]) + _leaves(node["second"])


def test_the_shipped_layout_shows_the_log_topics_in_map_3d_plot_and_log_panels() -> None:
    layout = json.loads(LAYOUT_PATH.read_text())  # the Foxglove app's "Export layout" format
    assert {"configById", "globalVariables", "userNodes", "playbackConfig", "layout"} <= set(layout)
    panels = layout["configById"]
    assert sorted(_leaves(layout["layout"])) == sorted(panels)
    by_type = {key.split("!")[0]: cfg for key, cfg in panels.items()}
    assert set(by_type) == {"map", "3D", "Plot", "RosOut"}  # the app's panel type ids
    on_map = by_type["map"]["topicColors"]
    fixes = [t for t in on_map if t != AREA_GEOJSON]
    assert fixes and all(expected_schema(t) == "foxglove.LocationFix" for t in fixes)
    assert AREA_GEOJSON in on_map and expected_schema(AREA_GEOJSON) == "foxglove.GeoJSON"
    assert {expected_schema(t) for t in by_type["3D"]["topics"]} == {
        "foxglove.Grid",
        "foxglove.SceneUpdate",
    }
    assert by_type["3D"]["topics"][ESTIMATE]["colorField"] in {"mean", "variance"}
    plotted = {p["value"] for p in by_type["Plot"]["paths"]}
    assert plotted == {f"{ITERATION}.max_variance", f"{ITERATION}.estimated_cost"}
    assert {v.split(".", 1)[1] for v in plotted} <= set(SCHEMAS["ecfleet.Iteration"]["properties"])
    assert expected_schema(by_type["RosOut"]["topicToRender"]) == "foxglove.Log"


@pytest.mark.parametrize("offered", [["foxglove.websocket.v1"], ["foxglove.sdk.v1"]])
def test_a_client_of_either_subprotocol_decodes_live_messages_and_gets_a_close_frame(
    tmp_path: Path, seed: int, offered: list[str]
) -> None:
    # foxglove.websocket.v1 alone is what @foxglove/ws-protocol, Lichtblick and older
    # Foxglove Studio offer; foxglove-sdk's own server refuses it with HTTP 400.
    with LiveView(port=0) as view:
        client = FoxgloveClient(view.url, offered)
        client.start()
        assert client.connected.wait(WAIT_S) and client.error is None
        fly_in_memory(tmp_path / "out", seed)
        wanted = ["/ec/iteration", "/vehicle/1/fix"]
        client.wait_for(wanted)
    client.join(WAIT_S)
    assert client.error is None and not client.is_alive()
    assert client.subprotocol == offered[0]
    assert client.server_info is not None and client.server_info["name"] == "ecfleet"
    assert client.close_code in (1000, 1001)  # a close frame, not a dropped connection
    by_topic = {ch["topic"]: ch for ch in client.channels.values()}
    for topic in wanted:
        channel = by_topic[topic]
        assert channel["encoding"] == "json" and channel["schemaEncoding"] == "jsonschema"
        schema = json.loads(channel["schema"])
        for _, payload in client.received[topic]:
            assert validate(json.loads(payload), schema) == [], topic


def test_a_v1_client_joining_mid_mission_gets_every_channel_and_can_unsubscribe(
    tmp_path: Path,
) -> None:
    with (
        LiveView(port=0) as view,
        MissionLog(tmp_path / "m.mcap", {"test": "live"}, START) as log,
    ):
        log.reading(Reading(1, 0.0, 0, 0.0, 1.0, 2.0, -10.0))
        with connect(view.url, subprotocols=["foxglove.websocket.v1"], open_timeout=WAIT_S) as ws:
            assert ws.subprotocol == "foxglove.websocket.v1"
            assert json.loads(ws.recv(WAIT_S))["op"] == "serverInfo"
            advertise = json.loads(ws.recv(WAIT_S))
            assert advertise["op"] == "advertise"
            channel = next(c for c in advertise["channels"] if c["topic"] == "/readings")
            ws.send(
                json.dumps({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": 99999}]})
            )
            status = json.loads(ws.recv(WAIT_S))
            assert status["op"] == "status" and "99999" in status["message"]
            sub = {"id": 7, "channelId": channel["id"]}
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [sub]}))
            # messages logged after the subscription arrive with its id; wait on the data
            # itself, not on a time: the subscribe may land after the first few readings
            got: bytes | None = None
            for i in range(1, 10_000):
                log.reading(Reading(1, 0.01 * i, 10 * i, 0.1 * i, 1.0, 2.0, -10.0))
                with contextlib.suppress(TimeoutError):
                    frame = ws.recv(0.05)
                    assert isinstance(frame, bytes)
                    got = frame
                    break
            assert got is not None and got[0] == 0x01
            sub_id, log_time = struct.unpack_from("<IQ", got, 1)
            assert sub_id == 7 and log_time >= START
            ws.send(json.dumps({"op": "unsubscribe", "subscriptionIds": [7]}))
            ws.send(json.dumps({"op": "bogus"}))  # answered after the unsubscribe is applied
            while isinstance(frame := ws.recv(WAIT_S), bytes):
                pass  # data sent before the unsubscribe was applied
            assert json.loads(frame)["op"] == "status"
            log.reading(Reading(1, 99.0, 10**6, 0.1, 1.0, 2.0, -10.0))
            with pytest.raises(TimeoutError):
                ws.recv(0.5)  # nothing after the unsubscribe (a bounded check of absence)


def test_a_v1_client_receives_what_was_logged_before_the_end_then_a_close_frame(
    tmp_path: Path,
) -> None:
    n = 200
    client: FoxgloveClient | None = None
    with (
        LiveView(port=0) as view,
        MissionLog(tmp_path / "m.mcap", {"test": "live"}, START) as log,
    ):
        log.reading(Reading(1, 0.0, 0, 0.0, 1.0, 2.0, -10.0))
        client = FoxgloveClient(view.url, ["foxglove.websocket.v1"])
        client.start()
        assert client.connected.wait(WAIT_S) and client.error is None
        for i in range(1, 10_000):  # until the client's subscription is in force
            log.reading(Reading(1, 0.01 * i, i, 0.1 * i, 1.0, 2.0, -10.0))
            with client.changed:
                if client.changed.wait_for(lambda: "/readings" in client.received, 0.05):
                    break
        for k in range(n):  # logged last, as the mission ends
            log.reading(Reading(1, 1.0, 10**6 + k, 1000.0 + k, 1.0, 2.0, -10.0))
    client.join(WAIT_S)
    assert client.error is None and not client.is_alive()
    assert client.close_code in (1000, 1001)
    _, payloads = logged(tmp_path / "m.mcap")
    last = sorted(payloads["/readings"])[-n:]
    assert set(last) <= set(client.received["/readings"])  # every one of them was served
