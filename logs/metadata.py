"""The mission log's metadata records (``log``, ``config``) and their checks; MCAP gives metadata no CRC."""

from __future__ import annotations

import hashlib
import re

LOG = "log"
CONFIG = "config"
LOG_FORMAT = "ecfleet-mission-log"
#: Version 2 adds the ``sha256`` of the config text to the ``config`` record.
LOG_FORMAT_VERSION = "2"
_NS = re.compile(r"[0-9]{1,20}")


def digest(text: str) -> str:
    """Hex SHA-256 of the UTF-8 bytes of ``text``."""
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def log_record(start_time_ns: int) -> dict[str, str]:
    """The ``log`` metadata record: format, version and controller time 0 (Unix ns)."""
    return {
        "format": LOG_FORMAT,
        "version": LOG_FORMAT_VERSION,
        "start_time_ns": str(start_time_ns),
    }


def config_record(config_json: str) -> dict[str, str]:
    """The ``config`` metadata record: the canonical JSON text (sorted keys) and its SHA-256."""
    return {"json": config_json, "sha256": digest(config_json)}


def is_mission_log(log: dict[str, str] | None) -> bool:
    """Whether a ``log`` record says the file was written by ecfleet's mission log."""
    return log is not None and log.get("format") == LOG_FORMAT


def config_problem(config: dict[str, str], log: dict[str, str] | None) -> str | None:
    """What is wrong with a ``config`` record, or None.

    A record with a ``sha256`` must match its text; a log of format version 2 or later must
    carry one (a version-1 log has none, and is not checked).
    """
    if "json" not in config:
        return "the 'config' metadata has no 'json' entry (damaged log)"
    expected = config.get("sha256")
    if expected is None:
        version = (log or {}).get("version", "")
        if is_mission_log(log) and version.isdigit() and int(version) >= 2:
            return "the 'config' metadata has lost its 'sha256' entry (damaged log)"
        return None
    if digest(config["json"]) != expected:
        return (
            "the 'config' metadata fails its SHA-256 check (damaged log; the attachment "
            "mission.json holds a CRC-checked copy of the mission)"
        )
    return None


def start_time_problem(log: dict[str, str]) -> str | None:
    """What is wrong with the ``start_time_ns`` of a ``log`` record (absent is fine), or None."""
    value = log.get("start_time_ns")
    if value is None or _NS.fullmatch(value):
        return None
    return f"the 'log' metadata start_time_ns must be an integer number of ns, got {value[:40]!r}"
