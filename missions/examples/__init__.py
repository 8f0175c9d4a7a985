"""The example mission files shipped with ecfleet (``paper.toml``, ``hexagon.toml``)."""

from __future__ import annotations

from importlib import resources
from pathlib import Path


def example_path(name: str = "paper.toml") -> Path:
    """Path of a mission file shipped in ``ecfleet.missions.examples``."""
    return Path(str(resources.files("ecfleet.missions.examples") / name))
