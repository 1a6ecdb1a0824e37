"""SORA 2.5 intrinsic ground risk class (iGRC): the table, encoded once.

JARUS SORA 2.5, main body, Table 2: the rows are the maximum population density
[people/km^2] over the operational volume and its ground risk buffer, the columns the UA's
maximum characteristic dimension *and* maximum speed -- the first column that covers both.
A UA of at most 250 g that flies at most 25 m/s has iGRC 1 whatever the density.

``None`` in the table is "not in SORA" (the operation belongs to the certified category).
The "controlled ground area" row needs the operator's declaration that nobody uninvolved is
there; saferoute never assumes it, so :func:`igrc` takes a density only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from saferoute.errors import InputError

DENSITY_BANDS: tuple[float, ...] = (5.0, 50.0, 500.0, 5_000.0, 50_000.0)
"""Upper edges [people/km^2] of the rows ``< 5`` ... ``< 50 000``; the last row is >= 50 000.
A density exactly on an edge belongs to the next row up (the table's rows are ``<``)."""

BAND_NAMES: tuple[str, ...] = ("< 5", "< 50", "< 500", "< 5 000", "< 50 000", ">= 50 000")

COLUMNS: tuple[tuple[float, float], ...] = (
    (1.0, 25.0),
    (3.0, 35.0),
    (8.0, 75.0),
    (20.0, 120.0),
    (40.0, 200.0),
)
"""``(max characteristic dimension [m], max speed [m/s])`` of each column."""

CONTROLLED_GROUND_AREA: tuple[int, ...] = (1, 1, 2, 3, 3)
"""The "controlled ground area" row (only with the operator's declaration; never assumed)."""

TABLE: tuple[tuple[int | None, ...], ...] = (
    (2, 3, 4, 5, 6),
    (3, 4, 5, 6, 7),
    (4, 5, 6, 7, 8),
    (5, 6, 7, 8, 9),
    (6, 7, 8, 9, 10),
    (7, 8, None, None, None),
)
"""iGRC by density row (:data:`BAND_NAMES`) and column (:data:`COLUMNS`)."""
IGRC_RANGE: tuple[int, int] = (1, 10)
"""The iGRC values a limit may name (the small-UA class 1 up to the table's highest)."""

SMALL_UA_MASS_KG = 0.25
SMALL_UA_SPEED_MPS = 25.0
"""The 250 g / 25 m/s rule: such a UA has iGRC 1."""

DEFAULT_DIMENSION_M = 1.0
DEFAULT_MAX_SPEED_MPS = 23.0
DEFAULT_MASS_KG = 0.9
"""Defaults for a small camera multirotor (about 0.9 kg, under 1 m across its propellers,
top speed about 21-23 m/s): the first column."""


@dataclass(frozen=True)
class Uas:
    """What the iGRC depends on besides the ground: the airframe's limits."""

    dimension_m: float = DEFAULT_DIMENSION_M
    """Maximum characteristic dimension (span, rotor-tip to rotor-tip diameter) [m]."""
    max_speed_mps: float = DEFAULT_MAX_SPEED_MPS
    """Maximum speed the UA can fly [m/s] (not the planned speed)."""
    mass_kg: float = DEFAULT_MASS_KG
    """Take-off mass [kg], for the 250 g rule."""

    def __post_init__(self) -> None:
        for name, v in (
            ("UAS dimension", self.dimension_m),
            ("UAS maximum speed", self.max_speed_mps),
            ("UAS mass", self.mass_kg),
        ):
            if not (math.isfinite(v) and v > 0):
                raise InputError(f"{name} must be a positive finite number, got {v!r}")

    @property
    def column(self) -> int:
        """Index of the first column of Table 2 covering both dimension and speed.

        Raises
        ------
        InputError
            Larger or faster than the last column (40 m, 200 m/s): not a SORA operation.
        """
        for i, (dim, speed) in enumerate(COLUMNS):
            if self.dimension_m <= dim and self.max_speed_mps <= speed:
                return i
        raise InputError(
            f"a UA of {self.dimension_m:g} m and {self.max_speed_mps:g} m/s is beyond SORA's "
            "Table 2 (at most 40 m and 200 m/s)"
        )

    @property
    def small(self) -> bool:
        """The 250 g / 25 m/s rule applies."""
        return self.mass_kg <= SMALL_UA_MASS_KG and self.max_speed_mps <= SMALL_UA_SPEED_MPS

    def column_name(self) -> str:
        dim, speed = COLUMNS[self.column]
        return f"{dim:g} m / {speed:g} m/s"


def band(density: float) -> int:
    """The row of Table 2 for a density [people/km^2] (0 for ``< 5``, 5 for ``>= 50 000``)."""
    if not (math.isfinite(density) and density >= 0):
        raise InputError(f"population density must be a finite number >= 0, got {density!r}")
    for i, edge in enumerate(DENSITY_BANDS):
        if density < edge:
            return i
    return len(DENSITY_BANDS)


def igrc(density: float, uas: Uas) -> int | None:
    """The intrinsic ground risk class, or ``None`` where Table 2 says "not in SORA"."""
    if uas.small:
        band(density)  # still refuses a nonsense density
        return 1
    return TABLE[band(density)][uas.column]


def max_density_for(max_igrc: int, uas: Uas) -> float:
    """The density [people/km^2] from which the iGRC exceeds ``max_igrc`` (inf: never).

    Raises
    ------
    InputError
        ``max_igrc`` is not an integer from 1 to 10.
    """
    low, high = IGRC_RANGE
    if isinstance(max_igrc, bool) or not isinstance(max_igrc, int) or not low <= max_igrc <= high:
        raise InputError(
            f"the maximum iGRC must be an integer from {low} to {high}, got {max_igrc!r}"
        )
    if uas.small:
        return math.inf
    col = uas.column
    for row, values in enumerate(TABLE):
        v = values[col]
        if v is None or v > max_igrc:
            return 0.0 if row == 0 else DENSITY_BANDS[row - 1]
    return math.inf
