"""The class map: a uint8 class raster on a :class:`~saferoute.geo.Grid`, with its weights.

Stored as a Cloud-Optimized GeoTIFF (see :func:`save` / :func:`load`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from saferoute.classes import Weights, weight_map
from saferoute.geo import Grid


@dataclass
class ClassMap:
    """Ground classes per pixel (codes in :mod:`saferoute.classes`) on a geo-registered grid."""

    classes: npt.NDArray[np.uint8]
    grid: Grid
    weights: Weights = field(default_factory=Weights)
    meta: dict[str, Any] = field(default_factory=dict)
    """Provenance: source file, its version or hash, bbox asked for, class rules version."""

    def __post_init__(self) -> None:
        if self.classes.dtype != np.uint8 or self.classes.shape != self.grid.shape:
            raise ValueError(
                f"classes must be uint8 of shape {self.grid.shape}, "
                f"got {self.classes.dtype} {self.classes.shape}"
            )

    def weight_array(self) -> npt.NDArray[np.float64]:
        """Per-pixel weights [dimensionless]."""
        return weight_map(self.classes, self.weights)
