"""Courses: boards laid end to end along +x onto one regular grid."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from common.errors import TerrainError

from .files import FORMAT_VERSION
from .heightmap import HeightMap, quarter_turns, regular_axis, resolution_pair


def compose(
    boards: Sequence[HeightMap],
    rotations: Sequence[float] | None = None,
    gap: float = 0.0,
    resolution=None,
) -> HeightMap:
    """Lay boards end to end along +x into one course on a regular grid.

    Each board is first rotated by its entry of `rotations` (degrees counter-clockwise,
    multiples of 90), then shifted so that its y starts at 0 and its x starts where the
    previous board ended plus `gap` (the first starts at x = 0). The course spans y from
    0 to the widest board; a narrower board is padded with its edge heights (the
    clamping of `HeightMap.height`). Gaps between boards are floor at height 0.
    The grid spacing is `resolution` or else the finest of the boards' resolutions.
    `meta["parts"]` records where each board went.
    """
    boards = list(boards)
    if not boards:
        raise TerrainError("compose: no boards given")
    if rotations is None:
        rotations = [0] * len(boards)
    if len(rotations) != len(boards):
        raise TerrainError(f"compose: {len(rotations)} rotations for {len(boards)} boards")
    if gap < 0:
        raise TerrainError(f"compose: gap must be >= 0, got {gap}")

    placed, parts, start = [], [], 0.0
    for board, deg in zip(boards, rotations):
        b = board.rotated90(quarter_turns(deg))
        b = b.shifted(start - b.x[0], -b.y[0])
        placed.append(b)
        parts.append(dict(name=board.name, rotation=float(deg), x0=float(b.x[0]), x1=float(b.x[-1])))
        start = float(b.x[-1]) + gap

    if resolution is None:
        res = min(min(b.resolution) for b in placed)
        rx = ry = res
    else:
        rx, ry = resolution_pair(resolution)
    x = regular_axis(0.0, placed[-1].x[-1], rx)
    y = regular_axis(0.0, max(b.y[-1] for b in placed), ry)
    z = np.zeros((y.size, x.size))
    # A column on a shared edge belongs to the later board.
    starts = np.array([b.x[0] for b in placed])
    owner = np.searchsorted(starts, x, side="right") - 1
    for k, b in enumerate(placed):
        cols = np.flatnonzero((owner == k) & (x <= b.x[-1] + 1e-12))
        if cols.size:
            z[:, cols] = b.height(x[cols][None, :], y[:, None])

    name = ",".join(p["name"] + (f"@{p['rotation']:g}" if p["rotation"] else "") for p in parts)
    meta = {"parts": parts, "gap": float(gap), "composed": True, "format": FORMAT_VERSION}
    return HeightMap(x, y, z, name=name, meta=meta)
