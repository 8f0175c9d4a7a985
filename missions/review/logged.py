"""The mission a log was written with, read back through the one mission-file reader."""

from __future__ import annotations

from ecfleet.logs.reader import MissionLogReader
from ecfleet.missions.files.config import MissionSpec, parse_mission


def logged_spec(reader: MissionLogReader) -> MissionSpec | None:
    """Validate the log's ``config`` metadata as a mission file; None if the log has none.

    The metadata's checksum is verified by the reader first, so a damaged log is reported
    as such; a config that fails validation names the log (not the original mission file).

    Raises
    ------
    LogFileError
        The config metadata is damaged (checksum mismatch) or not a JSON object.
    ConfigError
        The config is not a valid mission (one line naming the log and the field).
    """
    config = reader.config()
    if config is None:
        return None
    return parse_mission(config, f"{reader.path} (config metadata)")
