"""The flight rules a tiled map keeps: its obstacles baked into the classes, conservatively.

A tiled map holds the class raster only (:mod:`saferoute.tiles`), and the obstacle rule of a
single-file map (:class:`~saferoute.obstacles.ObstacleConstraint`) needs the obstacle layer
at the flight's altitude. So a map with an obstacle layer is tiled with its obstacles *baked
in*: every pixel within ``lateral_m`` of any mapped obstacle (top above 0 m) gets the class
code :data:`BLOCKED`, impassable whatever the weights. That is the library's own envelope for
a flight whose altitude minus clearance is 0 m, and it holds every envelope a flight can ask
for with ``altitude_m >= clearance_m`` and a lateral margin up to the baked one: a pixel the
flight's rule blocks (``top + clearance > altitude``, so ``top > 0``, within ``lateral``) is
blocked here too. :func:`check_flight` refuses, by name, a flight outside that.

So on a tiled map every mapped obstacle is impassable at any altitude (stricter than a
single-file map over low buildings; never less strict). Population layers are not tiled:
a tiled map has none (risk models that need them are refused by
:func:`saferoute.rules.ground_risk`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import numpy.typing as npt

from saferoute import obstacles
from saferoute.classes import Weights
from saferoute.errors import InputError
from saferoute.mapfile import ClassMap, Layer

BLOCKED = 255
"""Class code of a pixel no route may enter (unknown to :class:`~saferoute.classes.Weights`,
whose table maps it to ``inf``): the baked obstacle envelope."""
STRIP_PX = 1 << 22
"""Pixels per strip of rows the envelope is computed in (4 Mpx: its work arrays ~40 MB)."""
META_KEY = "obstacles_baked"
"""The tiled map's meta entry naming the baked rule: ``{"lateral_m": ..., "pixels": ...}``."""


def measure_lut(weights: Weights) -> npt.NDArray[np.float64]:
    """The weight table a receipt measures a tiled map with: :data:`BLOCKED` pixels at the
    dearest class's weight (a single-file map's receipt measures the ground under an
    obstacle at its class's weight; the baked map no longer knows that class, so the
    straight line's cost is an upper estimate there)."""
    lut = weights.lut()
    lut[BLOCKED] = max(weights.by_code().values())
    return lut


def bake_obstacles(cmap: ClassMap, lateral_m: float) -> ClassMap:
    """``cmap``'s classes with its obstacle envelope (every obstacle, at any altitude,
    grown by ``lateral_m``) set to :data:`BLOCKED`, and no layers: what a tiled map holds.

    A map without an obstacle layer is returned without its layers and marked as having no
    known obstacles (``lateral_m`` None in the meta).

    Raises
    ------
    InputError
        The map has a ``terrain`` layer: obstacle tops counted from a take-off point's
        ground cannot be baked for every take-off point (plan it as a single-file map).
    """
    if "terrain" in cmap.layers:
        raise InputError(
            "a map with a terrain layer cannot be tiled: its obstacle tops depend on the "
            "take-off point's ground (plan it as a single-file map)"
        )
    meta: dict[str, Any] = dict(cmap.meta)
    layer = cmap.layers.get("obstacles")
    if layer is None:
        meta[META_KEY] = {"lateral_m": None, "pixels": 0}
        return ClassMap(cmap.classes, cmap.grid, cmap.weights, meta)
    rule = obstacles.ObstacleConstraint(0.0, lateral_m)
    g = cmap.grid
    H, W = g.shape
    rows = max(1, STRIP_PX // W)
    pad = math.ceil(lateral_m / g.gsd_m) + 1  # every obstacle that can block a strip's pixel
    classes = cmap.classes.copy()
    blocked = 0
    for r0 in range(0, H, rows):  # by strips: the envelope's work arrays stay a strip's
        a, b = max(0, r0 - pad), min(H, r0 + rows + pad)
        strip = ClassMap(
            cmap.classes[a:b],
            g.window(a, 0, b - a, W),
            cmap.weights,
            layers={"obstacles": Layer(layer.values[a:b], layer.unit)},
        )
        env = rule.envelope_at(strip, 0.0, None)
        if env is None:
            continue
        mine = env[r0 - a : r0 - a + rows]
        classes[r0 : r0 + rows][mine] = BLOCKED
        blocked += int(mine.sum())
    meta[META_KEY] = {"lateral_m": float(lateral_m), "pixels": blocked}
    return ClassMap(classes, cmap.grid, cmap.weights, meta)


def check_flight(
    meta: dict[str, Any], altitude_m: float, clearance_m: float, lateral_m: float
) -> dict[str, Any]:
    """The receipt's ``obstacles`` section of a flight on a tiled map with ``meta``; an
    :class:`InputError` naming the option when the baked envelope does not hold the
    flight's (see the module's docstring).
    """
    obstacles.check_margins(clearance_m, lateral_m)
    baked = meta.get(META_KEY)
    if not isinstance(baked, dict) or baked.get("lateral_m") is None:
        return {"known": False, "note": "the map has no obstacle layer: obstacles not known"}
    baked_m = float(baked["lateral_m"])
    if lateral_m > baked_m:
        raise InputError(
            f"lateral_m {lateral_m:g} m is over the {baked_m:g} m baked into this tiled map's "
            f"obstacle envelope; accepted on it: 0-{baked_m:g} m"
        )
    if altitude_m < clearance_m:
        raise InputError(
            f"altitude_m {altitude_m:g} m is below clearance_m {clearance_m:g} m: on a tiled "
            "map the obstacle rule holds for altitude_m >= clearance_m only"
        )
    return {
        "known": True,
        "rule": "tiled map: every mapped obstacle is impassable at any altitude",
        "lateral_m": baked_m,
        "blocked_px": int(baked.get("pixels", 0)),
        "clearance_m": clearance_m,
        "requested_lateral_m": lateral_m,
    }
