"""The live Foxglove view: a real WebSocket client beside a mission, compared with the MCAP log it writes."""

from __future__ import annotations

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
from ecfleet.logs.schemas import SCHEMAS
from ecfleet.logs.topics import ESTIMATE, ITERATION, expected_schema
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

    def __init__(self, url: str) -> None:
        super().__init__(name="foxglove-test-client")
        self.url = url
        self.subprotocol: str | None = None
        self.channels: dict[int, dict[str, Any]] = {}  # channel id -> advertised channel
        self.received: dict[str, list[tuple[int, bytes]]] = {}  # topic -> (log time, payload)
        self.connected = threading.Event()
        self.changed = threading.Condition()
        self.error: BaseException | None = None

    def run(self) -> None:
        try:
            with connect(self.url, subprotocols=SUBPROTOCOLS, open_timeout=WAIT_S) as ws:
                self.subprotocol = ws.subprotocol
                for frame in ws:
                    self._handle(ws, frame)
        except ConnectionClosed:
            pass  # the server stopped: the mission is over
        except BaseException as exc:  # reported by the test
            self.error = exc
        finally:
            self.connected.set()

    def _handle(self, ws: Any, frame: str | bytes) -> None:
        if isinstance(frame, str):
            op = json.loads(frame)
            if op["op"] == "serverInfo":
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
    assert all(expected_schema(t) == "foxglove.LocationFix" for t in by_type["map"]["topicColors"])
    assert {expected_schema(t) for t in by_type["3D"]["topics"]} == {
        "foxglove.Grid",
        "foxglove.SceneUpdate",
    }
    assert by_type["3D"]["topics"][ESTIMATE]["colorField"] in {"mean", "variance"}
    plotted = {p["value"] for p in by_type["Plot"]["paths"]}
    assert plotted == {f"{ITERATION}.max_variance", f"{ITERATION}.estimated_cost"}
    assert {v.split(".", 1)[1] for v in plotted} <= set(SCHEMAS["ecfleet.Iteration"]["properties"])
    assert expected_schema(by_type["RosOut"]["topicToRender"]) == "foxglove.Log"
