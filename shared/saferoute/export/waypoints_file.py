"""Mission Planner / ArduPilot text missions: ``QGC WPL 110`` (``.waypoints``).

One header line, then one TAB-separated line of 12 columns per item, LF line endings::

    seq current frame command p1 p2 p3 p4 lat lon alt autocontinue

Integer columns are written as integers and lat/lon with 8 decimals: MAVSDK's importer rejects
``0.0`` in an integer column and a CR before the newline. Altitudes are metres in the row's
frame: 0 for home (frame 0, AMSL, unknown to saferoute), ``altitude_m`` above home (frame 3)
for the rest. The rows are :func:`saferoute.export.items.mission_items`.
"""

from __future__ import annotations

import math
from pathlib import Path

from saferoute.export.items import MissionItem, mission_items
from saferoute.fileio import atomic_write
from saferoute.mission import Mission

HEADER = "QGC WPL 110"


def format_e7(value: int) -> str:
    """Integer degrees x 1e7 -> decimal degrees with 8 decimals, exactly (no float rounding)."""
    whole, frac = divmod(abs(value), 10**7)
    return f"{'-' if value < 0 else ''}{whole}.{frac:07d}0"


def format_number(value: float) -> str:
    """A parameter or altitude: shortest fixed-point form, ``8`` not ``8.000000``."""
    if not math.isfinite(value):
        raise ValueError(f"mission parameters must be finite, got {value!r}")
    text = f"{value:.6f}".rstrip("0").rstrip(".")
    return "0" if text in ("", "-0") else text


def _row(item: MissionItem) -> str:
    cols = [
        str(item.seq),
        str(item.current),
        str(item.frame),
        str(item.command),
        *(format_number(p) for p in item.params),
        format_e7(item.x),
        format_e7(item.y),
        format_number(item.z),
        str(item.autocontinue),
    ]
    return "\t".join(cols)


def to_string(mission: Mission) -> str:
    """The ``.waypoints`` text of ``mission`` (LF line endings, final newline)."""
    return "\n".join([HEADER, *(_row(item) for item in mission_items(mission))]) + "\n"


def write(mission: Mission, path: Path) -> None:
    """Write ``mission`` as a ``.waypoints`` file, atomically."""
    # Bytes, not text mode: text mode would turn "\n" into "\r\n" on Windows.
    atomic_write(path, to_string(mission).encode("ascii"))
