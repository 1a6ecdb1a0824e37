"""Moving-object tracks: reading, resampling to the simulation clock, velocity and heading.

Modules:

- :mod:`saferoute.tracks.model` -- the data model: kinds, :class:`Track` and the columnar
  :class:`Tracks`;
- :mod:`saferoute.tracks.csvfile` -- our CSV (:func:`read_csv`, written by :func:`write_csv`);
- :mod:`saferoute.tracks.fcd` -- SUMO floating-car data, XML or CSV (:func:`read_fcd`), and
  SUMO's vehicle types (:func:`sumo_vtypes`);
- :mod:`saferoute.tracks.mot` -- MOTChallenge pixel tracks and a homography (:func:`read_mot`);
- :mod:`saferoute.tracks.rows` -- what the readers share: size limits, UTF-8, bad-row reports;
- :mod:`saferoute.tracks.timeline` -- :func:`resample`, velocity and heading, and the
  :class:`Timeline` the simulator reads objects through: tracks resampled onto a fixed clock,
  projected to a local metric frame, with smoothed velocities, in per-tick arrays, so that the
  state of every object present at a tick is a few array slices (:meth:`Timeline.at`).

:func:`read_tracks` picks the CSV or FCD reader from the content. Everything is importable from
``saferoute.tracks``.

Conventions: ``x`` east and ``y`` north [m]; velocity ``(vx, vy)`` [m/s]; heading [rad] from
north, clockwise, in ``[0, 2 pi)``, so that a point ``D`` metres ahead is
``(x + D sin(heading), y + D cos(heading))`` (the paper's dynamic path). An object slower than
``still_mps`` (0.3 m/s by default) stands still: speed and velocity 0, heading NaN.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from saferoute.tracks.csvfile import CSV_COLUMNS, read_csv, write_csv
from saferoute.tracks.fcd import read_fcd, sumo_vtypes
from saferoute.tracks.model import (
    DEFAULT_WIDTH_M,
    KIND_SYNONYMS,
    KINDS,
    MAX_SPEED_MPS,
    STILL_MPS,
    Track,
    Tracks,
    kind_of_type,
    normalize_kind,
)
from saferoute.tracks.mot import MOT_CLASSES, apply_homography, load_homography, read_mot
from saferoute.tracks.rows import DEFAULT_MAX_BYTES, DEFAULT_MAX_ROWS, MAX_PROBLEMS, peek, utf8_only
from saferoute.tracks.timeline import (
    Snapshot,
    Timeline,
    estimate_velocity,
    heading_of,
    resample,
)

__all__ = [
    "CSV_COLUMNS",
    "DEFAULT_MAX_BYTES",
    "DEFAULT_MAX_ROWS",
    "DEFAULT_WIDTH_M",
    "KINDS",
    "KIND_SYNONYMS",
    "MAX_PROBLEMS",
    "MAX_SPEED_MPS",
    "MOT_CLASSES",
    "STILL_MPS",
    "Snapshot",
    "Timeline",
    "Track",
    "Tracks",
    "apply_homography",
    "estimate_velocity",
    "heading_of",
    "kind_of_type",
    "load_homography",
    "normalize_kind",
    "read_csv",
    "read_fcd",
    "read_mot",
    "read_tracks",
    "resample",
    "sumo_vtypes",
    "write_csv",
]


@utf8_only
def read_tracks(path: str | Path, **kwargs: Any) -> Tracks:
    """Read a tracks CSV or SUMO FCD (XML or CSV), chosen by content; keyword arguments go
    to :func:`read_csv` or :func:`read_fcd`."""
    p = Path(path)
    head = peek(p, kwargs.get("max_bytes", DEFAULT_MAX_BYTES))
    first = head.lstrip().split("\n", 1)[0]
    if head.lstrip().startswith("<") or "timestep_time" in first:
        return read_fcd(p, **kwargs)
    return read_csv(p, **kwargs)
