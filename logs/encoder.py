"""What each mission-log record becomes in the MCAP file: its channel, schema, stamps and payload.

:class:`RecordEncoder` writes one queued record at a time onto an open :class:`mcap.writer.Writer`
(and the live Foxglove view, if any); :class:`~ecfleet.logs.writer.MissionLog` decides when.
"""

from __future__ import annotations

from typing import Any

import orjson
from mcap.writer import Writer

from ecfleet.logs import live as lv
from ecfleet.logs import scenes as sc
from ecfleet.logs import topics as tp
from ecfleet.logs.schemas import MESSAGE_ENCODING, SCHEMA_ENCODING, schema_bytes
from ecfleet.records import FleetEvent, Reading, Telemetry

__all__ = ["RecordEncoder"]

# orjson writes non-finite floats as null (as the metadata's sanitising does) and is ~5x faster
# than json: at 200 vehicles the log takes ~10,000 messages a second.
_JSON_OPTIONS = orjson.OPT_NON_STR_KEYS | orjson.OPT_SERIALIZE_NUMPY


def _dumps(payload: Any) -> bytes:
    """Compact JSON of one message payload (non-finite floats as null)."""
    return orjson.dumps(payload, option=_JSON_OPTIONS)


class RecordEncoder:
    """Channels, schemas and sequence numbers of one log, and the encoding of each record kind.

    Parameters
    ----------
    writer : mcap.writer.Writer
        The open MCAP writer.
    start_ns : int
        Unix time in ns of controller time 0.
    live : LiveView or None
        The live Foxglove view fed the same messages, if any.

    Attributes
    ----------
    latest_time : float
        The latest controller time of a record written so far, s (stamps the log's own events).
    """

    def __init__(self, writer: Writer, start_ns: int, live: lv.LiveView | None) -> None:
        self.writer = writer
        self.start_ns = start_ns
        self.live = live
        self.latest_time = 0.0
        self.boot_map = tp.BootClockMap()
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self._sequence: dict[int, int] = {}

    def _ns(self, t: float) -> int:
        return self.start_ns + round(t * 1e9)

    def _channel(self, topic: str) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            name = tp.schema_of(topic)
            sid = self._schemas.get(name)
            if sid is None:
                sid = self._schemas[name] = self.writer.register_schema(
                    name, SCHEMA_ENCODING, schema_bytes(name)
                )
            cid = self._channels[topic] = self.writer.register_channel(topic, MESSAGE_ENCODING, sid)
            self._sequence[cid] = 0
            if self.live is not None:
                self.live.add_channel(
                    topic, name, SCHEMA_ENCODING, MESSAGE_ENCODING, schema_bytes(name)
                )
        return cid

    def _emit(
        self, topic: str, payload: dict[str, Any], log_ns: int, publish_ns: int | None = None
    ) -> None:
        cid = self._channel(topic)
        seq = self._sequence[cid] = self._sequence[cid] + 1
        data = _dumps(payload)
        self.writer.add_message(
            cid, log_ns, data, log_ns if publish_ns is None else publish_ns, seq
        )
        if self.live is not None:
            self.live.publish(topic, data, log_ns)

    def handle(self, item: tuple[Any, ...]) -> None:
        """Write one queued record (``(kind, ...)``, see :class:`~ecfleet.logs.writer.MissionLog`)."""
        kind = item[0]
        if kind == "reading":
            r: Reading = item[1]
            ns = self._ns(r.received)
            pub = self._ns(
                min(r.received, self.boot_map.to_controller(r.vehicle, r.time_boot_ms, r.received))
            )
            self._emit(tp.READINGS, tp.reading_payload(r, ns), ns, pub)
            self.latest_time = max(self.latest_time, r.received)
        elif kind == "telemetry":
            t: Telemetry = item[1]
            ns = self._ns(t.time)
            pub = self._ns(
                min(t.time, self.boot_map.to_controller(t.vehicle, t.time_boot_ms, t.time))
            )
            self._emit(tp.telemetry_topic(t.vehicle), tp.telemetry_payload(t, ns), ns, pub)
            self._emit(tp.fix_topic(t.vehicle), tp.fix_payload(t, ns), ns, pub)
            self.latest_time = max(self.latest_time, t.time)
        elif kind == "closing":  # stamped here, after every message queued before it
            self.handle(
                ("event", FleetEvent(self.latest_time, "error", "log_closed_after_error", item[1]))
            )
        elif kind == "summary":
            self.writer.add_metadata("summary", {"json": item[1]})
        elif kind == "autopilots":
            self.writer.add_metadata("autopilots", item[1])
        else:
            self._handle_other(kind, item)

    def _handle_other(self, kind: str, item: tuple[Any, ...]) -> None:
        if kind in ("command", "event", "battery"):
            rec = item[1]
            ns = self._ns(rec.time)
            self.latest_time = max(self.latest_time, rec.time)
            if kind == "command":
                self._emit(tp.COMMANDS, tp.command_payload(rec, ns), ns)
            elif kind == "event":
                self._emit(tp.EVENTS, tp.event_payload(rec, ns), ns)
            else:
                self._emit(tp.battery_topic(rec.vehicle), tp.battery_payload(rec, ns), ns)
            return
        t = item[1]
        ns = self._ns(t)
        self.latest_time = max(self.latest_time, t)
        if kind == "setpoint":
            self._emit(tp.SETPOINTS, tp.setpoint_payload(item[2], item[3], ns), ns)
        elif kind == "measurement":
            k, vehicle, point, value = item[2:6]
            self._emit(tp.MEASUREMENTS, tp.measurement_payload(k, vehicle, point, value, ns), ns)
        elif kind == "iteration":
            self._emit(tp.ITERATION, tp.iteration_payload(ns, item[2]), ns)
        elif kind == "estimate":
            k, grid, mean, variance = item[2:6]
            self._emit(tp.ESTIMATE, sc.grid_payload(k, grid, mean, variance, ns), ns)
        elif kind == "partition":
            self._emit(tp.PARTITION, sc.partition_payload(item[2], item[3], item[4], ns), ns)
        elif kind == "area":
            vertices, holes, origin = item[2]
            self._emit(tp.AREA, sc.area_payload(vertices, holes, ns), ns)
            if origin is not None:
                self._emit(tp.AREA_GEOJSON, sc.area_geojson_payload(vertices, holes, origin), ns)
        else:  # pragma: no cover - the producer methods above are the only sources
            raise ValueError(f"unknown log item {kind!r}")
