"""Where boards live: the project's boards in data/boards/ and the real LittleDog boards
(`board_<NAME>.npz`) in a directory named by $TRAJLIB_TERRAIN_DIR."""

from __future__ import annotations

import os
from pathlib import Path

from common.config import REPO_ROOT
from common.errors import TerrainError

from .heightmap import HeightMap

BOARDS_DIR = REPO_ROOT / "data" / "boards"
TERRAIN_DIR_ENV = "TRAJLIB_TERRAIN_DIR"


def default_terrain_dir() -> Path | None:
    """The directory of real boards named by $TRAJLIB_TERRAIN_DIR, or None."""
    value = os.environ.get(TERRAIN_DIR_ENV)
    return Path(value) if value else None


def find_shared_terrain() -> Path | None:
    """For tests: `../shared/terrain/littledog` beside the checkout, if it exists."""
    path = REPO_ROOT.parent / "shared" / "terrain" / "littledog"
    return path if path.is_dir() else None


def project_board_names() -> list[str]:
    return sorted(p.stem for p in BOARDS_DIR.glob("*.npz"))


def project_board(name: str) -> HeightMap:
    """A board shipped with the project, `data/boards/<name>.npz`."""
    path = BOARDS_DIR / f"{name}.npz"
    if not path.is_file():
        raise TerrainError(
            f"unknown project board {name!r}; available: {', '.join(project_board_names()) or 'none'} "
            f"(regenerate with `python -m tools.terrain_tool generate data/boards`)"
        )
    hm = HeightMap.load(path)
    hm.name = name
    return hm


def real_board_names(terrain_dir) -> list[str]:
    return sorted(p.stem[len("board_"):] for p in Path(terrain_dir).glob("board_*.npz"))


def real_board(name: str, terrain_dir=None) -> HeightMap:
    """A real LittleDog board, `<terrain_dir>/board_<NAME>.npz` (default $TRAJLIB_TERRAIN_DIR)."""
    terrain_dir = terrain_dir if terrain_dir is not None else default_terrain_dir()
    if terrain_dir is None:
        raise TerrainError(
            f"real board {name!r}: no terrain directory; pass one or set {TERRAIN_DIR_ENV}"
        )
    terrain_dir = Path(terrain_dir)
    path = terrain_dir / f"board_{name}.npz"
    if not path.is_file():
        names = real_board_names(terrain_dir) if terrain_dir.is_dir() else []
        raise TerrainError(
            f"unknown real board {name!r} in {terrain_dir}; available: {', '.join(names) or 'none'}"
        )
    hm = HeightMap.load(path)
    hm.name = f"real:{name}"
    return hm
