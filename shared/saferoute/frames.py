"""Pictures of a replay, like the paper's figure: the map around the UAV, its path, the camera
footprint and the danger area, the objects with their motion vectors, replans marked.

:class:`FrameWriter` draws them as PNG files; :class:`FrameLog` keeps the same geometry as
JSON-ready numbers in map pixels, for a client to animate (the dashboard).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt
from PIL import Image

from saferoute.camera import rectangle_corners
from saferoute.export.preview import palette
from saferoute.geo import Grid
from saferoute.mapfile import ClassMap
from saferoute.replay import Frame, ReplayConfig

FloatArray = npt.NDArray[np.float64]

VIEW_M = 160.0
SCALE = 4.0
"""Picture pixels per metre."""


class FrameWriter:
    """Writes ``frame_00000.png`` ... into ``folder`` and, at :meth:`close`, ``replay.gif``."""

    def __init__(
        self,
        cmap: ClassMap,
        folder: Path,
        speed_mps: float,
        altitude_m: float,
        footprint_m: tuple[float, float],
        danger_area_s: float = 5.0,
        gif_every: int = 2,
    ) -> None:
        self.cmap = cmap
        self.folder = folder
        folder.mkdir(parents=True, exist_ok=True)
        self.footprint = footprint_m
        self.danger_side = 2.0 * speed_mps * danger_area_s
        self.count = 0
        self.gif: list[Image.Image] = []
        self.gif_every = gif_every
        self._rgb = palette()[cmap.classes]

    def __call__(self, fr: Frame) -> None:
        img = self.render(fr)
        cv2.imwrite(
            str(self.folder / f"frame_{self.count:05d}.png"), cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
        )
        if self.count % self.gif_every == 0 and len(self.gif) < 400:
            self.gif.append(
                Image.fromarray(cv2.resize(img, (img.shape[1] // 2, img.shape[0] // 2)))
            )
        self.count += 1

    def render(self, fr: Frame) -> npt.NDArray[np.uint8]:
        g = self.cmap.grid
        half = int(VIEW_M / g.gsd_m / 2)
        r, c = int(round(fr.uav_rc[0])), int(round(fr.uav_rc[1]))
        H, W = g.shape
        crop = np.zeros((2 * half, 2 * half, 3), dtype=np.uint8)
        r0, c0 = r - half, c - half
        rs, re = max(0, r0), min(H, r0 + 2 * half)
        cs, ce = max(0, c0), min(W, c0 + 2 * half)
        if rs < re and cs < ce:
            crop[rs - r0 : re - r0, cs - c0 : ce - c0] = self._rgb[rs:re, cs:ce]
        k = SCALE * g.gsd_m
        img = cv2.resize(crop, None, fx=k, fy=k, interpolation=cv2.INTER_NEAREST)

        def px(rc: npt.NDArray[np.float64]) -> npt.NDArray[np.int32]:
            rc = np.atleast_2d(rc)
            return np.stack([(rc[:, 1] - c0 + 0.5) * k, (rc[:, 0] - r0 + 0.5) * k], axis=1).astype(
                np.int32
            )

        def xy_to_rc(xy: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
            col, row = g.xy_to_pixel(xy[:, 0], xy[:, 1])
            return np.stack([row, col], axis=1)

        cv2.polylines(img, [px(fr.path_rc)], False, (30, 90, 255), 3, cv2.LINE_AA)
        fov = rectangle_rc(g, fr, *self.footprint)
        cv2.polylines(img, [px(fov)], True, (255, 255, 255), 2, cv2.LINE_AA)
        dang = rectangle_rc(g, fr, self.danger_side, self.danger_side)
        cv2.polylines(img, [px(dang)], True, (255, 200, 0), 2, cv2.LINE_AA)
        if fr.blobs is not None and len(fr.blobs):
            centres = xy_to_rc(np.stack([fr.blobs.x, fr.blobs.y], axis=1))
            for p, s, hit in zip(
                px(centres), fr.blobs.sigma_along, fr.blobs.collision, strict=True
            ):
                cv2.circle(
                    img,
                    (int(p[0]), int(p[1])),
                    max(3, int(s * SCALE)),
                    (255, 0, 255) if hit else (255, 140, 0),
                    1,
                    cv2.LINE_AA,
                )
        for i, (o, v) in enumerate(zip(fr.objects_rc, fr.velocity_rc, strict=True)):
            p = px(o)[0]
            colour = (255, 255, 0) if fr.in_fov[i] else (120, 120, 120)
            cv2.circle(img, (int(p[0]), int(p[1])), 4, colour, -1, cv2.LINE_AA)
            tip = px(o + 5.0 * v)[0]  # where it will be in 5 s
            cv2.arrowedLine(
                img,
                (int(p[0]), int(p[1])),
                (int(tip[0]), int(tip[1])),
                colour,
                1,
                cv2.LINE_AA,
                tipLength=0.2,
            )
        u = px(np.array(fr.uav_rc))[0]
        cv2.circle(img, (int(u[0]), int(u[1])), 7, (0, 0, 0), -1, cv2.LINE_AA)
        cv2.circle(img, (int(u[0]), int(u[1])), 7, (255, 255, 255), 2, cv2.LINE_AA)
        label = f"t = {fr.t_s:7.1f} s" + ("   replanned" if fr.replanned else "")
        cv2.putText(img, label, (10, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(
            img, label, (10, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (255, 255, 255), 1, cv2.LINE_AA
        )
        out: npt.NDArray[np.uint8] = img.astype(np.uint8)
        return out

    def close(self) -> Path | None:
        if not self.gif:
            return None
        path = self.folder / "replay.gif"
        self.gif[0].save(path, save_all=True, append_images=self.gif[1:], duration=100, loop=0)
        return path


def rectangle_rc(grid: Grid, fr: Frame, length_m: float, width_m: float) -> FloatArray:
    """The 4 corners ``(row, col)`` of a rectangle centred on the UAV along its heading."""
    ux, uy = grid.pixel_to_xy(np.array(fr.uav_rc[1]), np.array(fr.uav_rc[0]))
    xy = rectangle_corners((float(ux), float(uy)), fr.heading, length_m, width_m)
    col, row = grid.xy_to_pixel(xy[:, 0], xy[:, 1])
    return np.stack([row, col], axis=1)


def _r(a: npt.ArrayLike, nd: int = 2) -> Any:
    return np.round(np.asarray(a, dtype=np.float64), nd).tolist()


class FrameLog:
    """Every frame of a replay as numbers in map pixels ``(row, col)``, for an animation.

    Per frame: time [s], UAV position, camera footprint and danger square corners, the
    objects within ``radius_m`` of the UAV as ``[row, col, v_row, v_col, in_fov]`` (velocity in
    pixels/s), the dynamic strategy's Gaussians as ``[row, col, sigma_px, collision]``, and
    whether the path was replanned (``radius_m`` is widened to the footprint's half diagonal
    when that is larger). The path ahead is stored on the first frame and after
    each replan only (one point every ``path_step_m``), so a client keeps the last one.
    """

    def __init__(
        self,
        grid: Grid,
        footprint_m: tuple[float, float],
        danger_side_m: float,
        radius_m: float = 120.0,
        path_step_m: float = 3.0,
    ) -> None:
        self.grid = grid
        self.footprint = footprint_m
        self.danger_side = danger_side_m
        # never narrower than the footprint: every object the camera sees is listed
        self.radius_m = max(radius_m, 0.5 * float(np.hypot(*footprint_m)))
        self.radius_px = self.radius_m / grid.gsd_m
        self.path_step = max(1, round(path_step_m / grid.gsd_m))
        self.frames: list[dict[str, Any]] = []

    @classmethod
    def for_config(cls, grid: Grid, cfg: ReplayConfig) -> FrameLog:
        """The log of a replay flown with ``cfg`` (its camera, altitude and danger area)."""
        return cls(
            grid, cfg.camera.footprint_m(cfg.altitude_m), 2.0 * cfg.speed_mps * cfg.danger_area_s
        )

    def __call__(self, fr: Frame) -> None:
        uav = np.asarray(fr.uav_rc, dtype=np.float64)
        objects = np.column_stack([fr.objects_rc, fr.velocity_rc, fr.in_fov]).astype(np.float64)
        objects = objects[np.hypot(*(objects[:, :2] - uav).T) <= self.radius_px]
        record: dict[str, Any] = {
            "t_s": round(fr.t_s, 3),
            "uav": _r(uav),
            "fov": _r(rectangle_rc(self.grid, fr, *self.footprint)),
            "danger": _r(rectangle_rc(self.grid, fr, self.danger_side, self.danger_side)),
            "objects": _r(objects),
            "blobs": [],
            "replanned": fr.replanned,
        }
        if fr.blobs is not None and len(fr.blobs):
            col, row = self.grid.xy_to_pixel(fr.blobs.x, fr.blobs.y)
            sigma = fr.blobs.sigma_along / self.grid.gsd_m
            record["blobs"] = _r(np.column_stack([row, col, sigma, fr.blobs.collision]))
        if fr.replanned or not self.frames:
            path = fr.path_rc
            keep = np.unique(np.r_[np.arange(0, len(path), self.path_step), len(path) - 1])
            record["path"] = _r(path[keep])
        self.frames.append(record)

    def to_dict(self) -> dict[str, Any]:
        return {
            "gsd_m": self.grid.gsd_m,
            "width": self.grid.width,
            "height": self.grid.height,
            "footprint_m": list(self.footprint),
            "danger_side_m": self.danger_side,
            "radius_m": self.radius_m,
            "frames": self.frames,
        }
