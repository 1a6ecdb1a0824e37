"""Ground classes of the weight map and their weights.

Class codes are fixed (files and services depend on them). Weights are the paper's empirical
values by default and configurable per request.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
import numpy.typing as npt

from saferoute.errors import InputError

NODATA = 0
SAFE = 1
NEUTRAL = 2
DANGER = 3

CLASS_NAMES: dict[int, str] = {NODATA: "nodata", SAFE: "safe", NEUTRAL: "neutral", DANGER: "danger"}


@dataclass(frozen=True)
class Weights:
    """Cost multiplier per class (dimensionless; a step costs length [m] x weight).

    ``nodata`` is ground the source says nothing about; it is treated as dangerous by default,
    since people may be there.
    """

    safe: float = 5.0
    neutral: float = 20.0
    danger: float = 100.0
    nodata: float = 100.0

    def __post_init__(self) -> None:
        for name, value in self._items():
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise InputError(f"weight {name!r} must be a number, got {value!r}")
            if not (math.isfinite(value) and 0.01 <= value <= 1e6):
                raise InputError(f"weight {name!r} must be between 0.01 and 1e6, got {value!r}")

    def by_code(self) -> dict[int, float]:
        return {NODATA: self.nodata, SAFE: self.safe, NEUTRAL: self.neutral, DANGER: self.danger}

    def lut(self) -> npt.NDArray[np.float64]:
        """A 256-entry lookup table code -> weight; unknown codes are impassable (inf)."""
        table = np.full(256, np.inf)
        for code, weight in self.by_code().items():
            table[code] = weight
        return table

    def _items(self) -> list[tuple[str, float]]:
        # not dataclasses.asdict: it deep-copies, and a batch of missions builds thousands
        return [(f.name, getattr(self, f.name)) for f in fields(self)]

    def to_dict(self) -> dict[str, float]:
        return {k: float(v) for k, v in self._items()}

    @classmethod
    def from_dict(cls, data: dict[str, float]) -> Weights:
        unknown = set(data) - set(CLASS_NAMES.values())
        if unknown:
            raise InputError(
                f"unknown class in weights: {sorted(unknown)}; "
                f"accepted: {sorted(CLASS_NAMES.values())}"
            )
        return cls(**data)


def weight_map(classes: npt.NDArray[np.uint8], weights: Weights) -> npt.NDArray[np.float64]:
    """Per-pixel weights of a class raster."""
    return weights.lut()[classes]
