"""The live view's WebSocket front: ``foxglove.websocket.v1`` served here, ``foxglove.sdk.v1`` relayed to foxglove-sdk.

foxglove-sdk 0.30's server accepts only the ``foxglove.sdk.v1`` subprotocol (the constant
``SUBPROTOCOL`` in ``rust/foxglove/src/websocket/handshake.rs``; any other offer gets HTTP 400)
and its Python API has no option to change that. Clients of the public ws-protocol spec
(``@foxglove/ws-protocol``, Lichtblick, older Foxglove Studio) offer only
``foxglove.websocket.v1``. So one ``websockets`` server on the public port negotiates the
subprotocol and:

- relays a ``foxglove.sdk.v1`` connection frame by frame to the SDK server on a loopback port
  of its own, so those clients get exactly the SDK's protocol;
- serves a ``foxglove.websocket.v1`` connection itself: the small part of the public spec
  (``foxglove/ws-protocol`` ``docs/spec.md``) a read-only live view needs: ``serverInfo``,
  ``advertise`` (every channel to a client that joins mid-mission), ``subscribe`` /
  ``unsubscribe``, ``status`` for a bad request, and binary message data (opcode 0x01,
  subscription id uint32 LE, log time uint64 LE in ns, payload).

A relay in front of the SDK was chosen over serving both subprotocols ourselves because
``foxglove.sdk.v1`` is the SDK's to evolve; the public v1 spec is frozen and small. At the end
of the mission every client gets a close frame (1001, going away), which the SDK server alone
does not send.
"""

from __future__ import annotations

import asyncio
import base64
import collections
import contextlib
import json
import logging
import struct
import threading
import time
from dataclasses import dataclass, field
from typing import Any

from websockets.asyncio.client import connect
from websockets.asyncio.server import ServerConnection, serve
from websockets.exceptions import ConnectionClosed
from websockets.typing import Subprotocol

_LOG = logging.getLogger(__name__)
SDK_SUBPROTOCOL = Subprotocol("foxglove.sdk.v1")
WS_SUBPROTOCOL = Subprotocol("foxglove.websocket.v1")
MESSAGE_DATA = 0x01  # the spec's binary opcode for message data
_DATA_HEADER = struct.Struct("<BIQ")  # opcode, subscription id, log time (ns)
_BINARY_SCHEMAS = {"protobuf", "flatbuffer"}  # the spec sends these schemas base64-encoded
_WARNING = 1  # status level
START_TIMEOUT_S = 30.0  # bound of the wait for the front's event loop to bind
DRAIN_S = 2.0  # at the end, bound of the wait for slow clients to receive their backlog


@dataclass(frozen=True)
class Advertised:
    """One channel as a ``foxglove.websocket.v1`` ``advertise`` lists it.

    Parameters
    ----------
    id : int
        Channel id, unique in the server.
    topic, encoding, schema_name, schema_encoding : str
        The channel's topic, message encoding, schema name and schema encoding.
    schema : bytes
        The schema's bytes (text for ``jsonschema``, base64-encoded on the wire for binary
        schema encodings).
    """

    id: int
    topic: str
    encoding: str
    schema_name: str
    schema_encoding: str
    schema: bytes

    def to_json(self) -> dict[str, Any]:
        """The channel object of an ``advertise`` message."""
        if self.schema_encoding in _BINARY_SCHEMAS:
            text = base64.b64encode(self.schema).decode("ascii")
        else:
            text = self.schema.decode("utf-8")
        return {
            "id": self.id,
            "topic": self.topic,
            "encoding": self.encoding,
            "schemaName": self.schema_name,
            "schemaEncoding": self.schema_encoding,
            "schema": text,
        }


@dataclass(eq=False)  # hashed by identity: a set member
class _Client:
    """A ``foxglove.websocket.v1`` client's subscriptions and outgoing frames."""

    backlog: int
    subscriptions: dict[int, int] = field(default_factory=dict)  # subscription id -> channel
    control: collections.deque[str] = field(default_factory=collections.deque)
    data: collections.deque[bytes] = field(init=False)
    wake: asyncio.Event = field(default_factory=asyncio.Event)
    idle: asyncio.Event = field(default_factory=asyncio.Event)  # set: nothing left to send
    done: bool = False

    def __post_init__(self) -> None:
        self.data = collections.deque(maxlen=self.backlog)

    def send_json(self, message: dict[str, Any]) -> None:
        self.control.append(json.dumps(message, separators=(",", ":")))
        self.idle.clear()
        self.wake.set()

    def send_data(self, frame: bytes) -> bool:
        """Queue one message-data frame; True when the backlog was full (its oldest dropped)."""
        full = len(self.data) == self.backlog
        self.data.append(frame)  # a full deque drops its oldest frame
        self.idle.clear()
        self.wake.set()
        return full


class LiveFront:
    """The public WebSocket server of the live view, on an event loop in a thread of its own.

    Parameters
    ----------
    host : str
        Address to bind.
    port : int
        TCP port, 0 for any free one (then read :attr:`port` after :meth:`start`).
    upstream_port : int
        Loopback TCP port of the foxglove-sdk server that ``foxglove.sdk.v1`` clients are
        relayed to.
    name : str
        Server name in ``serverInfo``.
    backlog : int
        Message-data frames that may wait for one slow ``foxglove.websocket.v1`` client;
        beyond it the oldest are dropped (counted in :attr:`client_dropped`).
    """

    def __init__(
        self, host: str, port: int, upstream_port: int, name: str, backlog: int = 1024
    ) -> None:
        self._host, self._port, self._upstream = host, port, upstream_port
        self._name, self._backlog = name, backlog
        self._channels: dict[int, Advertised] = {}
        self._clients: set[_Client] = set()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stopping: asyncio.Event | None = None
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._abandoned = False  # start() gave up waiting: the loop ends as soon as it runs
        self._dropped = 0  # written by the event loop only
        self._session = ""

    @property
    def port(self) -> int:
        """The TCP port served."""
        return self._port

    @property
    def client_dropped(self) -> int:
        """Message-data frames dropped from slow ``foxglove.websocket.v1`` clients' backlogs."""
        return self._dropped

    # ------------------------------------------------------------------ any thread
    def start(self) -> None:
        """Bind and serve; raises the bind's ``OSError`` when the port cannot be had."""
        self._session = str(time.time_ns())  # tells a client's reconnection from a new server
        self._thread = threading.Thread(target=self._run, name=f"live-front {self._port}")
        self._thread.start()
        if not self._ready.wait(START_TIMEOUT_S):
            self._abandoned = True
            self._thread = None
            raise OSError(f"the live view's server did not start within {START_TIMEOUT_S} s")
        if self._error is not None:
            self._thread.join()
            self._thread = None
            raise self._error

    def stop(self) -> None:
        """Close every client with a close frame (1001, going away) and end the thread."""
        if self._thread is None:
            return
        if self._loop is not None and self._stopping is not None:
            with contextlib.suppress(RuntimeError):  # the loop already ended (it failed)
                self._loop.call_soon_threadsafe(self._stopping.set)
        self._thread.join()
        self._thread = None

    def advertise(self, channel: Advertised) -> None:
        """Add ``channel`` and advertise it to every connected client (thread-safe)."""
        self._call(self._advertise, channel)

    def deliver(self, channel_id: int, data: bytes, log_time_ns: int) -> None:
        """Send one message of ``channel_id`` to its subscribers (thread-safe, never blocks)."""
        self._call(self._deliver, channel_id, data, log_time_ns)

    def _call(self, fn: Any, *args: Any) -> None:
        loop = self._loop
        if loop is None:
            return
        with contextlib.suppress(RuntimeError):  # the loop has closed: the view is ending
            loop.call_soon_threadsafe(fn, *args)

    # ------------------------------------------------------------------ event loop
    def _run(self) -> None:
        try:
            asyncio.run(self._main())
        except BaseException as exc:  # handed to start() (bind) or logged (later)
            if not self._ready.is_set():
                self._error = exc
                self._ready.set()
            else:
                _LOG.exception("live view: the WebSocket front failed")

    async def _main(self) -> None:
        self._stopping = asyncio.Event()
        async with serve(
            self._handle,
            self._host,
            self._port,
            subprotocols=[SDK_SUBPROTOCOL, WS_SUBPROTOCOL],  # the SDK's own when offered
            max_size=None,
        ) as server:
            self._port = server.sockets[0].getsockname()[1]
            self._loop = asyncio.get_running_loop()
            self._ready.set()
            if not self._abandoned:
                await self._stopping.wait()
                await self._drain()
            server.close(code=1001, reason="mission over")
            await server.wait_closed()
        self._loop = None

    async def _drain(self) -> None:
        """Let every ``foxglove.websocket.v1`` client receive what is queued for it (bounded)."""
        waits = [c.idle.wait() for c in self._clients]
        if waits:
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(DRAIN_S):
                    await asyncio.gather(*waits)

    def _advertise(self, channel: Advertised) -> None:
        self._channels[channel.id] = channel
        message = {"op": "advertise", "channels": [channel.to_json()]}
        for client in self._clients:
            client.send_json(message)

    def _deliver(self, channel_id: int, data: bytes, log_time_ns: int) -> None:
        for client in self._clients:
            for sub_id, subscribed in client.subscriptions.items():
                if subscribed == channel_id:
                    frame = _DATA_HEADER.pack(MESSAGE_DATA, sub_id, log_time_ns) + data
                    self._dropped += client.send_data(frame)

    async def _handle(self, ws: ServerConnection) -> None:
        try:
            if ws.subprotocol == SDK_SUBPROTOCOL:
                await self._relay(ws)
            else:
                await self._serve_v1(ws)
        except ConnectionClosed:
            pass  # the client left, or the server is closing

    # ------------------------------------------------------------------ foxglove.sdk.v1
    async def _relay(self, ws: ServerConnection) -> None:
        url = f"ws://127.0.0.1:{self._upstream}"
        upstream = connect(url, subprotocols=[SDK_SUBPROTOCOL], max_size=None, compression=None)
        async with upstream as sdk, asyncio.TaskGroup() as tg:
            tg.create_task(_pump(ws, sdk))
            tg.create_task(_pump(sdk, ws))

    # ------------------------------------------------------------------ foxglove.websocket.v1
    async def _serve_v1(self, ws: ServerConnection) -> None:
        client = _Client(self._backlog)
        client.send_json(
            {
                "op": "serverInfo",
                "name": self._name,
                "capabilities": [],
                "supportedEncodings": [],
                "metadata": {},
                "sessionId": self._session,
            }
        )
        if self._channels:
            channels = [ch.to_json() for ch in self._channels.values()]
            client.send_json({"op": "advertise", "channels": channels})
        self._clients.add(client)
        try:
            async with asyncio.TaskGroup() as tg:
                tg.create_task(_send_loop(ws, client))
                try:
                    async for frame in ws:
                        if isinstance(frame, str):
                            self._request(client, frame)
                finally:
                    client.done = True
                    client.wake.set()
        finally:
            self._clients.discard(client)

    def _request(self, client: _Client, frame: str) -> None:
        try:
            op = json.loads(frame)
            kind = op["op"]
            if kind == "subscribe":
                for sub in op["subscriptions"]:
                    sub_id, channel_id = int(sub["id"]), int(sub["channelId"])
                    if channel_id not in self._channels:
                        _status(client, f"Unknown channel ID: {channel_id}")
                    elif sub_id in client.subscriptions:
                        _status(client, f"Subscription ID already in use: {sub_id}")
                    else:
                        client.subscriptions[sub_id] = channel_id
            elif kind == "unsubscribe":
                for sub_id in op["subscriptionIds"]:
                    client.subscriptions.pop(int(sub_id), None)
            else:
                _status(client, f"Unsupported operation: {kind}")
        except (ValueError, KeyError, TypeError) as exc:
            _status(client, f"Invalid request: {exc!r}")


def _status(client: _Client, message: str) -> None:
    client.send_json({"op": "status", "level": _WARNING, "message": message})


async def _send_loop(ws: ServerConnection, client: _Client) -> None:
    """Send the client's frames, control messages first, until its connection ends."""
    while True:
        await client.wake.wait()
        client.wake.clear()
        if client.done:
            return
        try:
            while client.control or client.data:
                queue = client.control if client.control else client.data
                await ws.send(queue.popleft())
        except ConnectionClosed:
            return
        client.idle.set()


async def _pump(src: Any, dst: Any) -> None:
    """Forward every frame of ``src`` to ``dst`` as it is (text or binary); close ``dst`` after."""
    try:
        async for frame in src:
            await dst.send(frame)
    except ConnectionClosed:
        pass
    finally:
        await dst.close(code=1001, reason="mission over")
