"""Terrain specs (grammar in docs/terrain.md): a file, a project board, `real:<NAME>`, each
optionally `@<deg>`, or several of those separated by commas (a course)."""

from __future__ import annotations

import re
from pathlib import Path

from common.errors import TerrainError

from .compose import compose
from .heightmap import HeightMap, quarter_turns
from .registry import default_terrain_dir, project_board, real_board


_ROTATION = re.compile(r"^(?P<item>.*?)@(?P<deg>[+-]?\d+)$")


def _load_item(item: str, terrain_dir) -> HeightMap:
    if not item:
        raise TerrainError("terrain spec has an empty board name")
    if item.lower().endswith((".npz", ".mat")):
        return HeightMap.load(item)
    if item.startswith("real:"):
        return real_board(item[len("real:"):], terrain_dir)
    return project_board(item)


def _parse_item(text: str) -> tuple[str, int]:
    text = text.strip()
    m = _ROTATION.match(text)
    if m:
        return m["item"].strip(), int(m["deg"])
    return text, 0


def load_terrain(spec, terrain_dir=None, resolution=None, gap: float = 0.0) -> HeightMap:
    """Resolve a terrain spec (grammar in docs/terrain.md) into one HeightMap.

    - a file `*.npz` / `*.mat`, a project board name (`rocks1`) or `real:<NAME>`;
      any of them with `@<deg>` (multiple of 90) to rotate it counter-clockwise;
    - several of those separated by commas: a course, composed along +x (`compose`).

    A single board keeps its own coordinates; a course starts at x = 0, y = 0.
    `terrain_dir` holds the real boards (default $TRAJLIB_TERRAIN_DIR).
    """
    if isinstance(spec, HeightMap):
        return spec
    if isinstance(spec, Path):
        return HeightMap.load(spec)
    spec = str(spec).strip()
    if terrain_dir is None:
        terrain_dir = default_terrain_dir()
    items = [_parse_item(part) for part in spec.split(",")]
    if len(items) == 1:
        item, deg = items[0]
        hm = _load_item(item, terrain_dir)
        hm = hm.rotated90(quarter_turns(deg)) if deg else hm
        return hm.resampled(resolution) if resolution is not None else hm
    boards = [_load_item(item, terrain_dir) for item, _ in items]
    course = compose(boards, [deg for _, deg in items], gap=gap, resolution=resolution)
    course.meta["spec"] = spec
    return course
