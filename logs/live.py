"""Live Foxglove view of a flying mission: the mission log's channels served over the Foxglove WebSocket protocol.

Both subprotocols are served on one port: ``foxglove.sdk.v1`` (the Foxglove app, relayed to an
in-process foxglove-sdk server) and ``foxglove.websocket.v1`` (the public ws-protocol spec:
``@foxglove/ws-protocol`` clients, Lichtblick, older Foxglove Studio), which foxglove-sdk 0.30
refuses and :mod:`ecfleet.logs.live_front` serves itself; the module says why.
"""

from __future__ import annotations

import contextlib
import contextvars
import logging
import queue
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any

from ecfleet.checks import check_int
from ecfleet.errors import InputError, ParameterError

if TYPE_CHECKING:  # imported where used, so that `ecfleet --help` does not load the SDK
    import foxglove

    from ecfleet.logs.live_front import LiveFront

_LOG = logging.getLogger(__name__)
DEFAULT_PORT = 8765  # the Foxglove app's default for "Foxglove WebSocket" connections
DEFAULT_HOST = "127.0.0.1"
#: The shipped Foxglove layout (Map, 3D, Plot, Log panels) for these topics.
LAYOUT_PATH = Path(__file__).with_name("layouts") / "ecfleet.json"
_STOP = object()
_ACTIVE: contextvars.ContextVar[LiveView | None] = contextvars.ContextVar(
    "ecfleet_live_view", default=None
)


class LivePortInUse(InputError):
    """The live view's TCP port cannot be bound (taken by another process, or not permitted)."""

    def __init__(self, host: str, port: int, cause: str) -> None:
        self.host, self.port = host, port
        super().__init__(
            f"--live: cannot serve on TCP {host}:{port} ({cause}); stop the other process "
            "or give another port, e.g. --live 8766"
        )


@contextlib.contextmanager
def serving(port: int | None, announce: Callable[[str], None]) -> Iterator[LiveView | None]:
    """Serve a :class:`LiveView` on ``port`` for the block; nothing when ``port`` is None.

    ``announce`` receives one line with the address to open in Foxglove and the layout file.
    """
    if port is None:
        yield None
        return
    with LiveView(port) as view:
        announce(
            f"live view: {view.url} (Foxglove: Open connection > Foxglove WebSocket; "
            f"layout {LAYOUT_PATH})"
        )
        yield view


def active() -> LiveView | None:
    """The live view a mission log opened now should feed: the innermost open :class:`LiveView`."""
    return _ACTIVE.get()


class LiveView:
    """A Foxglove WebSocket server fed by every mission log opened inside its ``with`` block.

    The mission log registers each channel here with the schema it writes to the MCAP file
    and hands over every encoded message (:meth:`publish`), so a Foxglove client sees the
    same topics, schemas and payloads as the log, live. The server runs in-process on the
    SDK's own threads; one publisher thread of ours passes messages to it, so the log's
    writer thread never waits for a client.

    Parameters
    ----------
    port : int
        TCP port, 0 for any free one (then read :attr:`port`).
    host : str
        Address to bind; the default serves this machine only.
    queue_size : int
        Messages that may wait for the publisher thread; beyond it messages are dropped
        (never the log's copy) and counted in :attr:`dropped`.

    Notes
    -----
    A client that reads slower than the mission logs loses the oldest messages of its own
    backlog in the server (the SDK's ``message_backlog_size`` for ``foxglove.sdk.v1``
    clients, :class:`~ecfleet.logs.live_front.LiveFront`'s ``backlog`` for
    ``foxglove.websocket.v1`` ones); other clients and the log are not affected. When the
    block ends every client gets a close frame (1001, going away).
    """

    def __init__(
        self, port: int = DEFAULT_PORT, host: str = DEFAULT_HOST, queue_size: int = 10_000
    ) -> None:
        import foxglove

        self._port = check_int(port, "port", "LiveView (--live)", minimum=0)
        if self._port > 65535:
            raise ParameterError("port", "LiveView (--live)", "an int in 0..65535", port)
        self._host = host
        size = check_int(queue_size, "queue_size", "LiveView")
        self._queue: queue.Queue[Any] = queue.Queue(maxsize=size)
        self._context = foxglove.Context()
        self._channels: dict[str, tuple[foxglove.Channel, int]] = {}  # topic -> SDK, v1 id
        self._server: foxglove.WebSocketServer | None = None
        self._front: LiveFront | None = None
        self._thread: threading.Thread | None = None
        self._token: contextvars.Token[LiveView | None] | None = None
        self._dropped = 0  # written by the log's writer thread only
        self._failed = 0  # written by the publisher thread only
        self._published = 0

    @property
    def port(self) -> int:
        """The TCP port served (the one chosen by the system when created with port 0)."""
        return self._front.port if self._front is not None else self._port

    @property
    def url(self) -> str:
        """``ws://HOST:PORT``, the address to open in Foxglove."""
        return f"ws://{self._host}:{self.port}"

    @property
    def dropped(self) -> int:
        """Messages not served: the publisher queue was full, or the server refused them."""
        return self._dropped + self._failed

    @property
    def published(self) -> int:
        """Messages handed to the server (delivered to every subscribed client's backlog)."""
        return self._published

    def __enter__(self) -> LiveView:
        import foxglove

        from ecfleet.logs.live_front import LiveFront

        if self._server is not None:
            raise RuntimeError("LiveView is already open")
        # The SDK serves foxglove.sdk.v1 behind the front, on a loopback port of its own.
        self._server = foxglove.start_server(
            name="ecfleet", host="127.0.0.1", port=0, context=self._context
        )
        self._front = LiveFront(self._host, self._port, self._server.port, name="ecfleet")
        try:
            self._front.start()
        except OSError as exc:
            self._front = None
            self._server.stop()
            self._server = None
            raise LivePortInUse(self._host, self._port, exc.strerror or str(exc)) from None
        self._thread = threading.Thread(target=self._run, name=f"live-view {self.port}")
        self._thread.start()
        self._token = _ACTIVE.set(self)
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if self._token is not None:
            _ACTIVE.reset(self._token)
            self._token = None
        if self._thread is not None:
            self._queue.put(_STOP)  # blocking put: the stop marker must not be dropped
            self._thread.join()
            self._thread = None
        if self._front is not None:  # close frames first, then the SDK behind the front
            self._front.stop()
            self._front = None
        if self._server is not None:
            self._server.stop()
            self._server = None

    # ----------------------------------------------------------------- mission-log side
    def add_channel(
        self,
        topic: str,
        schema_name: str,
        schema_encoding: str,
        message_encoding: str,
        schema: bytes,
    ) -> None:
        """Advertise ``topic`` with the schema the log registers for it (idempotent per topic)."""
        import foxglove

        from ecfleet.logs.live_front import Advertised

        if topic in self._channels:
            return
        channel = foxglove.Channel(
            topic,
            schema=foxglove.Schema(name=schema_name, encoding=schema_encoding, data=schema),
            message_encoding=message_encoding,
            context=self._context,
        )
        channel_id = len(self._channels) + 1
        self._channels[topic] = (channel, channel_id)
        if self._front is not None:
            self._front.advertise(
                Advertised(
                    channel_id, topic, message_encoding, schema_name, schema_encoding, schema
                )
            )

    def publish(self, topic: str, data: bytes, log_time_ns: int) -> None:
        """Serve one encoded message of ``topic`` (registered by :meth:`add_channel`); never blocks."""
        try:
            self._queue.put_nowait((self._channels[topic], data, log_time_ns))
        except queue.Full:
            self._dropped += 1

    # ----------------------------------------------------------------- publisher thread
    def _run(self) -> None:
        get = self._queue.get
        while True:
            item = get()
            if item is _STOP:
                return
            (channel, channel_id), data, log_time_ns = item
            try:
                channel.log(data, log_time=log_time_ns)
                if self._front is not None:
                    self._front.deliver(channel_id, data, log_time_ns)
            except Exception:  # the view must outlive one bad message: counted and logged
                self._failed += 1
                _LOG.exception("live view: cannot serve a message on %s", channel.topic())
                continue
            self._published += 1
