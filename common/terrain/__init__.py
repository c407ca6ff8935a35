"""Terrain height maps: the ground the robot walks on, for the planner and the simulator.

A `HeightMap` is a height field on a rectilinear grid in the world (terrain) frame: x along
the course, y across it, z up, metres. Its layout is that of the LittleDog board files:
`z[i, j]` is the height at `(x[j], y[i])` (rows follow y, MATLAB `mesh(x, y, Z)`).

One job per module; this package re-exports their public names:

- `heightmap`: the map itself (interpolation, rotate, shift, crop, resample, replace a region);
- `files`: reading and writing board files (`.npz`, the original `.mat`);
- `compose`: boards laid end to end into a course;
- `boards`: the generators of the project's own boards (shipped in `data/boards/`);
- `registry`: where boards live (project boards, real boards in $TRAJLIB_TERRAIN_DIR);
- `spec`: the terrain spec grammar, e.g. `"flat,rocks1,real:B,real:C@90"`.

The file format and the spec grammar are in `docs/terrain.md`.
"""

from .boards import (BOARD_SIZE, DEFAULT_RESOLUTION, SHIPPED_BOARDS, flat_board, generate_shipped_boards,
                     logs_board, rocks_board, slope_board, steps_board)
from .compose import compose
from .files import FORMAT_VERSION
from .heightmap import HeightMap
from .registry import (BOARDS_DIR, REPO_ROOT, TERRAIN_DIR_ENV, default_terrain_dir, find_shared_terrain,
                       project_board, project_board_names, real_board, real_board_names)
from .spec import load_terrain

__all__ = [
    "BOARD_SIZE", "BOARDS_DIR", "DEFAULT_RESOLUTION", "FORMAT_VERSION", "REPO_ROOT", "SHIPPED_BOARDS",
    "TERRAIN_DIR_ENV", "HeightMap", "compose", "default_terrain_dir", "find_shared_terrain",
    "flat_board", "generate_shipped_boards", "load_terrain", "logs_board",
    "project_board", "project_board_names", "real_board", "real_board_names", "rocks_board",
    "slope_board", "steps_board",
]
