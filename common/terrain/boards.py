"""The project's own boards, generated from a seed: flat, rocks, logs, steps, slope.

They stand in for the real LittleDog boards where those are not available; the ones named
in SHIPPED_BOARDS ship in data/boards/ (`trajlib terrain generate data/boards` rewrites them).
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np

from common.errors import TerrainError

from .files import FORMAT_VERSION
from .heightmap import HeightMap, regular_axis, resolution_pair

#: Side of one LittleDog terrain board, metres (the real boards are 0.61 m x 0.61 m).
BOARD_SIZE = 0.61
#: Default grid spacing of generated boards: half the real boards' 1.19 mm, which is
#: finer than a LittleDog foot (about 2 cm) and keeps the shipped files small.
DEFAULT_RESOLUTION = 0.0024


def _board_grid(resolution, size=BOARD_SIZE):
    rx, ry = resolution_pair(resolution)
    x = regular_axis(0.0, size, rx)
    y = regular_axis(0.0, size, ry)
    return x, y, np.meshgrid(x, y)


def _generated(x, y, z, name, generator, resolution, **params):
    meta = dict(generator=generator, resolution=float(np.mean(resolution_pair(resolution))),
                format=FORMAT_VERSION, **params)
    # Boards stand on the floor: heights are never below it.
    return HeightMap(x, y, np.maximum(z, 0.0), name=name, meta=meta)


def flat_board(resolution=DEFAULT_RESOLUTION) -> HeightMap:
    """A flat board at height 0 (like the real board FA)."""
    x, y, _ = _board_grid(resolution)
    return _generated(x, y, np.zeros((y.size, x.size)), "flat", "flat_board", resolution)


def rocks_board(seed: int = 0, resolution=DEFAULT_RESOLUTION, n_rocks: int = 45) -> HeightMap:
    """Rounded rocks 1-6 cm high glued on a flat board, like the LittleDog rock boards.

    Each rock is an elliptical cap (semi-axes 2-6 cm, random orientation); where rocks
    overlap the higher one shows, as for real rocks lying side by side.
    """
    rng = np.random.default_rng(seed)
    x, y, (X, Y) = _board_grid(resolution)
    z = np.zeros_like(X)
    for _ in range(n_rocks):
        cx, cy = rng.uniform(0.0, BOARD_SIZE, size=2)
        a, b = rng.uniform(0.02, 0.06, size=2)
        h = rng.uniform(0.01, 0.06)
        th = rng.uniform(0.0, np.pi)
        c, s = np.cos(th), np.sin(th)
        u = ((X - cx) * c + (Y - cy) * s) / a
        v = (-(X - cx) * s + (Y - cy) * c) / b
        cap = h * np.sqrt(np.clip(1.0 - u * u - v * v, 0.0, None))
        np.maximum(z, cap, out=z)
    return _generated(x, y, z, f"rocks{seed}", "rocks_board", resolution, seed=int(seed), n_rocks=n_rocks)


def logs_board(seed: int = 0, resolution=DEFAULT_RESOLUTION, n_logs: int | None = None,
               stones: int = 0) -> HeightMap:
    """Cylindrical logs lying across the course (roughly along y), 2-5 cm high.

    Logs of radius 3-5 cm are partly sunk into the board, spaced evenly along x with
    jitter and turned up to about 7 degrees off the y axis. The first and last 3 cm of
    the board stay flat, so a log never runs into a neighbouring board. `stones` rounded
    stones 1-3 cm high (drawn after the logs, so 0 gives the board without them) lie
    between and on the logs: a log looks the same all along its length, and the stones
    tell one place along it from another.
    """
    rng = np.random.default_rng(seed)
    x, y, (X, Y) = _board_grid(resolution)
    n = int(rng.integers(3, 5)) if n_logs is None else int(n_logs)
    margin = 0.08
    pitch = (BOARD_SIZE - 2 * margin) / n
    z = np.zeros_like(X)
    for k in range(n):
        xc = margin + (k + 0.5) * pitch + rng.uniform(-0.15, 0.15) * pitch
        r = rng.uniform(0.03, 0.05)
        h = rng.uniform(0.02, min(0.05, r))  # visible height; the axis sits at h - r <= 0
        yaw = rng.uniform(-0.12, 0.12)
        # Distance from the log's axis, a line through (xc, centre) along (sin yaw, cos yaw).
        d = (X - xc) * np.cos(yaw) - (Y - BOARD_SIZE / 2) * np.sin(yaw)
        top = (h - r) + np.sqrt(np.clip(r * r - d * d, 0.0, None))
        np.maximum(z, np.where(np.abs(d) < r, top, 0.0), out=z)
    extra = {}
    if stones:
        logs = z.copy()
        for _ in range(int(stones)):
            cx, cy = rng.uniform(margin / 2, BOARD_SIZE - margin / 2), rng.uniform(0.0, BOARD_SIZE)
            a, b = rng.uniform(0.015, 0.035, size=2)
            h = rng.uniform(0.01, 0.03)
            u, v = (X - cx) / a, (Y - cy) / b
            # A stone sits on the log or the board under its centre (never on another stone).
            base = float(logs[int(round(cy / BOARD_SIZE * (y.size - 1))), int(round(cx / BOARD_SIZE * (x.size - 1)))])
            np.maximum(z, base + h * np.sqrt(np.clip(1.0 - u * u - v * v, 0.0, None)) * (u * u + v * v < 1), out=z)
        extra["stones"] = int(stones)
    return _generated(x, y, z, f"logs{seed}", "logs_board", resolution, seed=int(seed), n_logs=n, **extra)


def steps_board(seed: int = 0, resolution=DEFAULT_RESOLUTION, n_steps: int | None = None) -> HeightMap:
    """Terraces rising along +x: 3-5 steps of 2-5 cm, straight across y.

    Treads are 10-15 cm deep on average (at least 6 cm). The first tread is at height
    0, so the board continues a flat board laid before it.
    """
    rng = np.random.default_rng(seed)
    x, y, (X, _) = _board_grid(resolution)
    n = int(rng.integers(3, 6)) if n_steps is None else int(n_steps)
    tread = BOARD_SIZE / (n + 1)
    edges = tread * np.arange(1, n + 1) + rng.uniform(-0.2, 0.2, size=n) * tread
    rises = rng.uniform(0.02, 0.05, size=n)
    z = np.zeros_like(X)
    for e, h in zip(edges, rises):
        z += np.where(X >= e, h, 0.0)
    return _generated(
        x, y, z, f"steps{seed}", "steps_board", resolution, seed=int(seed),
        edges=[float(e) for e in edges], rises=[float(h) for h in rises],
    )


def slope_board(grade: float = 0.1, resolution=DEFAULT_RESOLUTION) -> HeightMap:
    """A plane rising along +x with the given grade (rise over run), starting at 0."""
    if grade < 0:
        raise TerrainError(f"slope_board: grade must be >= 0 (heights stay >= 0), got {grade}")
    x, y, (X, _) = _board_grid(resolution)
    return _generated(x, y, grade * X, "slope", "slope_board", resolution, grade=float(grade))


#: The boards shipped in data/boards: name -> (generator, keyword arguments).
SHIPPED_BOARDS: dict[str, tuple[Callable[..., HeightMap], dict]] = {
    "flat": (flat_board, {}),
    "rocks1": (rocks_board, {"seed": 1}),
    "rocks2": (rocks_board, {"seed": 2}),
    "logs1": (logs_board, {"seed": 1}),
    "steps1": (steps_board, {"seed": 1}),
    "slope1": (slope_board, {"grade": 0.1}),
    # Harder boards, on which the plain crawl falls: the shipped demonstrations' terrains.
    "rocks3_dense": (rocks_board, {"seed": 3, "n_rocks": 90}),
    "rocks4_dense": (rocks_board, {"seed": 4, "n_rocks": 90}),
    "logs2_stones": (logs_board, {"seed": 2, "n_logs": 5, "stones": 60}),
    "logs3_stones": (logs_board, {"seed": 3, "n_logs": 5, "stones": 60}),
}


def generate_shipped_boards(outdir, resolution=DEFAULT_RESOLUTION) -> list[Path]:
    """Write every board of SHIPPED_BOARDS to `outdir/<name>.npz` (float32 on disk)."""
    outdir = Path(outdir)
    paths = []
    for name, (gen, kwargs) in SHIPPED_BOARDS.items():
        hm = gen(resolution=resolution, **kwargs)
        hm.name = name
        paths.append(hm.save(outdir / f"{name}.npz", dtype=np.float32))
    return paths
