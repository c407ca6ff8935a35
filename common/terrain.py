"""Terrain height maps: the ground the robot walks on, for the planner and the simulator.

A `HeightMap` is a height field on a rectilinear grid in the world (terrain) frame: x along
the course, y across it, z up, metres. Its layout is that of the LittleDog board files:
`z[i, j]` is the height at `(x[j], y[i])` (rows follow y, MATLAB `mesh(x, y, Z)`).

This module loads boards (`.npz`, original `.mat`), writes them atomically, interpolates
heights, transforms boards (rotate, shift, crop, resample, replace a region) and composes
them into courses. It also generates the project's own boards from a seed, which ship in
`data/boards/`, and resolves terrain specs such as `"flat,rocks1,real:B,real:C@90"`.
The file format and the spec grammar are in `docs/terrain.md`.
"""

from __future__ import annotations

import json
import logging
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from common.atomic import atomic_path
from common.errors import TerrainError

log = logging.getLogger(__name__)

#: Side of one LittleDog terrain board, metres (the real boards are 0.61 m x 0.61 m).
BOARD_SIZE = 0.61
#: Default grid spacing of generated boards: half the real boards' 1.19 mm, which is
#: finer than a LittleDog foot (about 2 cm) and keeps the shipped files small.
DEFAULT_RESOLUTION = 0.0024
#: Version of the project's own .npz layout, stored in `meta["format"]`.
FORMAT_VERSION = 1

REPO_ROOT = Path(__file__).resolve().parents[1]
BOARDS_DIR = REPO_ROOT / "data" / "boards"
TERRAIN_DIR_ENV = "TRAJLIB_TERRAIN_DIR"


def _validate(x, y, z, label):
    """Return (x, y, z) as float64 arrays or raise TerrainError naming `label`."""
    where = f"terrain '{label}'"
    try:
        x = np.array(x, dtype=np.float64)
        y = np.array(y, dtype=np.float64)
        z = np.array(z, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise TerrainError(f"{where}: x, y and z must be numeric arrays ({e})") from None
    for axis, a in (("x", x), ("y", y)):
        if a.ndim != 1:
            raise TerrainError(f"{where}: {axis} must be 1-D, got shape {a.shape}")
        if a.size < 2:
            raise TerrainError(f"{where}: {axis} needs at least 2 samples, got {a.size}")
        if not np.all(np.isfinite(a)):
            bad = int(np.flatnonzero(~np.isfinite(a))[0])
            raise TerrainError(f"{where}: {axis} is not finite at index {bad}")
        steps = np.diff(a)
        if not np.all(steps > 0):
            bad = int(np.flatnonzero(steps <= 0)[0]) + 1
            raise TerrainError(f"{where}: {axis} is not strictly increasing at index {bad}")
    if z.shape != (y.size, x.size):
        raise TerrainError(
            f"{where}: z has shape {z.shape}, expected (len(y), len(x)) = ({y.size}, {x.size})"
        )
    if not np.all(np.isfinite(z)):
        bad = np.argwhere(~np.isfinite(z))[0]
        raise TerrainError(
            f"{where}: z is not finite at row {bad[0]}, column {bad[1]} "
            f"({int((~np.isfinite(z)).sum())} bad values); fill holes before use"
        )
    return x, y, z


def _regular_axis(lo, hi, resolution):
    """Samples from lo to hi inclusive, spacing as close to `resolution` as divides the span."""
    n = max(2, int(round((hi - lo) / resolution)) + 1)
    return np.linspace(lo, hi, n)


def _resolution_pair(resolution):
    if np.ndim(resolution) == 0:
        rx = ry = float(resolution)
    else:
        rx, ry = (float(r) for r in resolution)
    if not (rx > 0 and ry > 0 and np.isfinite(rx) and np.isfinite(ry)):
        raise TerrainError(f"resolution must be positive and finite, got {resolution!r}")
    return rx, ry


def _quarter_turns(degrees):
    """Number of counter-clockwise quarter turns for a rotation in degrees (multiple of 90)."""
    if float(degrees) % 90 != 0:
        raise TerrainError(f"rotation must be a multiple of 90 degrees, got {degrees}")
    return int(round(float(degrees) / 90)) % 4


@dataclass(eq=False)
class HeightMap:
    """Heights `z[i, j]` at `(x[j], y[i])`, metres; `x`, `y` strictly increasing.

    `name` is a short label for logs and plots; `meta` records provenance (source file,
    generator and seed, composition) and is saved with the map.
    """

    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    name: str = ""
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        self.x, self.y, self.z = _validate(self.x, self.y, self.z, self.name or "<unnamed>")

    # -- geometry -------------------------------------------------------------------

    @property
    def shape(self) -> tuple[int, int]:
        """(ny, nx), the shape of `z`."""
        return self.z.shape

    @property
    def resolution(self) -> tuple[float, float]:
        """Mean grid spacing (dx, dy), metres."""
        return (
            float(self.x[-1] - self.x[0]) / (self.x.size - 1),
            float(self.y[-1] - self.y[0]) / (self.y.size - 1),
        )

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(xmin, xmax, ymin, ymax), metres."""
        return (float(self.x[0]), float(self.x[-1]), float(self.y[0]), float(self.y[-1]))

    def contains(self, xq, yq) -> np.ndarray:
        """True where (xq, yq) lies on the map, edges included (broadcasts)."""
        xq, yq = np.asarray(xq, dtype=np.float64), np.asarray(yq, dtype=np.float64)
        return (xq >= self.x[0]) & (xq <= self.x[-1]) & (yq >= self.y[0]) & (yq <= self.y[-1])

    def height(self, xq, yq):
        """Bilinear height at (xq, yq); arrays broadcast, the result has their shape.

        Queries outside the map are clamped to the nearest edge, so the board continues
        flat at its border height: a foot or a simulator ray just past the edge sees the
        edge, not a cliff or NaN. Use `contains` to tell such queries apart.
        """
        xq, yq = np.broadcast_arrays(
            np.asarray(xq, dtype=np.float64), np.asarray(yq, dtype=np.float64)
        )
        shape = xq.shape
        j, tx = self._cell(self.x, xq.ravel())
        i, ty = self._cell(self.y, yq.ravel())
        nx = self.x.size
        zf = self.z.ravel()
        k = i
        k *= nx
        k += j
        # Interpolate along x on the two bracketing rows, then along y (np.take and
        # in-place arithmetic: this runs on every simulator contact query).
        lower = np.take(zf, k)
        lower += (np.take(zf, k + 1) - lower) * tx
        k += nx
        upper = np.take(zf, k)
        upper += (np.take(zf, k + 1) - upper) * tx
        upper -= lower
        upper *= ty
        upper += lower
        return upper.reshape(shape)[()]

    @staticmethod
    def _cell(axis, q):
        """Index of the cell holding each (clamped) query and the fraction across it."""
        q = np.clip(q, axis[0], axis[-1])
        n = axis.size
        step = (axis[-1] - axis[0]) / (n - 1)
        deviation = np.max(np.abs(axis - (axis[0] + step * np.arange(n))))
        if deviation < 0.25 * np.min(np.diff(axis)):
            # Nearly regular axis (all boards): direct index, off by at most one cell,
            # then fixed against the real samples; several times faster than a binary
            # search on scattered queries.
            idx = ((q - axis[0]) * (1.0 / step)).astype(np.intp)
            np.clip(idx, 0, n - 2, out=idx)
            idx -= np.take(axis, idx) > q
            idx += np.take(axis, idx + 1) <= q
        else:
            idx = np.searchsorted(axis, q, side="right") - 1
        np.clip(idx, 0, n - 2, out=idx)
        q -= np.take(axis, idx)
        q *= np.take(1.0 / np.diff(axis), idx)
        return idx, q

    # -- files ----------------------------------------------------------------------

    @classmethod
    def load(cls, path) -> "HeightMap":
        """Load a `.npz` (board layout or the project's own) or an original `.mat` board."""
        path = Path(path)
        suffix = path.suffix.lower()
        if suffix == ".npz":
            x, y, z, name, meta = _read_npz(path)
        elif suffix == ".mat":
            x, y, z, name, meta = _read_mat(path)
        else:
            raise TerrainError(f"terrain '{path}': unknown file type {path.suffix!r} (use .npz or .mat)")
        x, y, z = _validate(x, y, z, str(path))
        meta = dict(meta)
        meta.setdefault("source", str(path))
        log.debug("loaded terrain %s: %d x %d samples", path, x.size, y.size)
        return cls(x, y, z, name=name, meta=meta)

    def save(self, path, dtype=np.float64) -> Path:
        """Write the map as compressed `.npz` atomically; `dtype=np.float32` halves the size."""
        path = Path(path)
        if path.suffix.lower() != ".npz":
            raise TerrainError(f"terrain '{path}': can only save .npz files")
        meta = dict(self.meta)
        meta.setdefault("format", FORMAT_VERSION)
        try:
            meta_json = json.dumps(meta, sort_keys=True)
        except (TypeError, ValueError) as e:
            raise TerrainError(f"terrain '{self.name}': meta is not JSON-serialisable ({e})") from None
        with atomic_path(path) as tmp:
            # An open file, so numpy cannot append a suffix to the temporary name.
            with open(tmp, "wb") as f:
                np.savez_compressed(
                    f,
                    x=self.x.astype(dtype),
                    y=self.y.astype(dtype),
                    z=self.z.astype(dtype),
                    name=np.array(self.name),
                    meta=np.array(meta_json),
                )
        log.info("wrote terrain %s (%s, %d x %d)", path, self.name, self.x.size, self.y.size)
        return path

    # -- transformations ------------------------------------------------------------

    def _derived(self, x, y, z, op, **params):
        meta = dict(self.meta)
        meta["history"] = list(meta.get("history", [])) + [dict(op=op, **params)]
        return HeightMap(x, y, z, name=self.name, meta=meta)

    def rotated90(self, k: int = 1) -> "HeightMap":
        """Board rotated by k * 90 degrees counter-clockwise (seen from above, about +z).

        The rotation is about the board's centre; the result is then placed so that its
        axes start where the original's do (for a square board the extent is unchanged).
        Samples are permuted, not interpolated, so heights are exact.
        """
        k = int(k) % 4
        x, y, z = self.x, self.y, self.z
        x0, y0 = x[0], y[0]
        if k == 0:
            return self._derived(x, y, z, "rotated90", k=0)
        if k == 1:
            # (x, y) -> (-y, x): new columns run along old -y, new rows along old +x.
            nx_ = x0 + (y[-1] - y[::-1])
            ny_ = y0 + (x - x0)
            nz = z[::-1, :].T
        elif k == 2:
            nx_ = x0 + (x[-1] - x[::-1])
            ny_ = y0 + (y[-1] - y[::-1])
            nz = z[::-1, ::-1]
        else:
            # (x, y) -> (y, -x)
            nx_ = x0 + (y - y0)
            ny_ = y0 + (x[-1] - x[::-1])
            nz = z[:, ::-1].T
        return self._derived(nx_, ny_, np.ascontiguousarray(nz), "rotated90", k=k)

    def shifted(self, dx: float = 0.0, dy: float = 0.0, dz: float = 0.0) -> "HeightMap":
        """The same map moved by (dx, dy, dz) metres."""
        return self._derived(
            self.x + dx, self.y + dy, self.z + dz, "shifted", dx=float(dx), dy=float(dy), dz=float(dz)
        )

    def resampled(self, resolution) -> "HeightMap":
        """Bilinear resampling onto a regular grid over the same extent.

        `resolution` is one spacing or (dx, dy); the spacing actually used is the nearest
        that divides the extent evenly, so the corners are kept.
        """
        rx, ry = _resolution_pair(resolution)
        x = _regular_axis(self.x[0], self.x[-1], rx)
        y = _regular_axis(self.y[0], self.y[-1], ry)
        z = self.height(x[None, :], y[:, None])
        return self._derived(x, y, z, "resampled", resolution=[rx, ry])

    def cropped(self, xmin: float, xmax: float, ymin: float, ymax: float) -> "HeightMap":
        """The samples inside [xmin, xmax] x [ymin, ymax] (no interpolation)."""
        tol = 1e-9  # bounds computed from the same floats as the axes should keep their sample
        cols = np.flatnonzero((self.x >= xmin - tol) & (self.x <= xmax + tol))
        rows = np.flatnonzero((self.y >= ymin - tol) & (self.y <= ymax + tol))
        if cols.size < 2 or rows.size < 2:
            raise TerrainError(
                f"terrain '{self.name}': crop [{xmin}, {xmax}] x [{ymin}, {ymax}] keeps fewer "
                f"than 2 samples per axis of extent {self.extent}"
            )
        z = self.z[rows[0] : rows[-1] + 1, cols[0] : cols[-1] + 1]
        return self._derived(
            self.x[cols[0] : cols[-1] + 1], self.y[rows[0] : rows[-1] + 1], z, "cropped",
            xmin=float(xmin), xmax=float(xmax), ymin=float(ymin), ymax=float(ymax),
        )

    def replaced_region(
        self, xmin: float, xmax: float, ymin: float, ymax: float, source: "HeightMap",
        source_origin: tuple[float, float] | None = None,
    ) -> "HeightMap":
        """This map with the rectangle [xmin, xmax] x [ymin, ymax] taken from `source`.

        The paper's modification experiment: one part of a terrain replaced by other rocks.
        The point `source_origin` of the source (default: its lower corner) lands on
        (xmin, ymin); pass `source_origin=(xmin, ymin)` to copy the source's heights at the
        same world coordinates. Source queries past its edge clamp (see `height`).
        """
        if not (xmax > xmin and ymax > ymin):
            raise TerrainError(f"terrain '{self.name}': empty region [{xmin}, {xmax}] x [{ymin}, {ymax}]")
        sx0, sy0 = (source.x[0], source.y[0]) if source_origin is None else source_origin
        cols = (self.x >= xmin) & (self.x <= xmax)
        rows = (self.y >= ymin) & (self.y <= ymax)
        z = self.z.copy()
        if cols.any() and rows.any():
            xs = self.x[cols] - xmin + sx0
            ys = self.y[rows] - ymin + sy0
            z[np.ix_(rows, cols)] = source.height(xs[None, :], ys[:, None])
        else:
            log.warning("terrain '%s': region [%g, %g] x [%g, %g] holds no samples",
                        self.name, xmin, xmax, ymin, ymax)
        return self._derived(
            self.x, self.y, z, "replaced_region", xmin=float(xmin), xmax=float(xmax),
            ymin=float(ymin), ymax=float(ymax), source=source.name,
            source_origin=[float(sx0), float(sy0)],
        )


# -- reading files ------------------------------------------------------------------


def _read_npz(path):
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except Exception as e:  # zip, zlib, pickle and OS errors all mean "unreadable"
        raise TerrainError(f"terrain '{path}': cannot read .npz ({type(e).__name__}: {e})") from None
    zkey = "z" if "z" in arrays else "Z" if "Z" in arrays else None
    missing = [k for k in ("x", "y") if k not in arrays] + ([] if zkey else ["z"])
    if missing:
        raise TerrainError(
            f"terrain '{path}': missing array(s) {', '.join(missing)} "
            f"(has {', '.join(sorted(arrays)) or 'nothing'}); expected x, y, z"
        )
    name = str(arrays["name"]) if "name" in arrays else path.stem
    meta = {}
    if "meta" in arrays:
        try:
            meta = json.loads(str(arrays["meta"]))
        except ValueError as e:
            raise TerrainError(f"terrain '{path}': meta is not valid JSON ({e})") from None
        if not isinstance(meta, dict):
            raise TerrainError(f"terrain '{path}': meta must be a JSON object")
    return arrays["x"], arrays["y"], arrays[zkey], name, meta


def _read_mat(path):
    import scipy.io

    try:
        data = scipy.io.loadmat(path)
    except Exception as e:  # scipy raises ValueError, MatReadError, OSError, ... by case
        raise TerrainError(f"terrain '{path}': cannot read .mat ({type(e).__name__}: {e})") from None
    zkey = "Z" if "Z" in data else "z" if "z" in data else None
    missing = [k for k in ("x", "y") if k not in data] + ([] if zkey else ["Z"])
    if missing:
        names = sorted(k for k in data if not k.startswith("__"))
        raise TerrainError(
            f"terrain '{path}': missing variable(s) {', '.join(missing)} "
            f"(has {', '.join(names) or 'nothing'}); expected x, y, Z"
        )
    z = np.asarray(data[zkey])
    x, y = np.asarray(data["x"]), np.asarray(data["y"])
    # Some MATLAB files hold meshgrid matrices instead of vectors; take one row/column.
    if x.ndim == 2 and x.shape == z.shape and min(x.shape) > 1:
        x = x[0, :]
    if y.ndim == 2 and y.shape == z.shape and min(y.shape) > 1:
        y = y[:, 0]
    return np.squeeze(x), np.squeeze(y), z, path.stem, {"source_format": "mat"}


# -- composition --------------------------------------------------------------------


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
        b = board.rotated90(_quarter_turns(deg))
        b = b.shifted(start - b.x[0], -b.y[0])
        placed.append(b)
        parts.append(dict(name=board.name, rotation=float(deg), x0=float(b.x[0]), x1=float(b.x[-1])))
        start = float(b.x[-1]) + gap

    if resolution is None:
        res = min(min(b.resolution) for b in placed)
        rx = ry = res
    else:
        rx, ry = _resolution_pair(resolution)
    x = _regular_axis(0.0, placed[-1].x[-1], rx)
    y = _regular_axis(0.0, max(b.y[-1] for b in placed), ry)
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


# -- generators -----------------------------------------------------------------------


def _board_grid(resolution, size=BOARD_SIZE):
    rx, ry = _resolution_pair(resolution)
    x = _regular_axis(0.0, size, rx)
    y = _regular_axis(0.0, size, ry)
    return x, y, np.meshgrid(x, y)


def _generated(x, y, z, name, generator, resolution, **params):
    meta = dict(generator=generator, resolution=float(np.mean(_resolution_pair(resolution))),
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


def logs_board(seed: int = 0, resolution=DEFAULT_RESOLUTION, n_logs: int | None = None) -> HeightMap:
    """Cylindrical logs lying across the course (roughly along y), 2-5 cm high.

    Logs of radius 3-5 cm are partly sunk into the board, spaced evenly along x with
    jitter and turned up to about 7 degrees off the y axis. The first and last 3 cm of
    the board stay flat, so a log never runs into a neighbouring board.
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
    return _generated(x, y, z, f"logs{seed}", "logs_board", resolution, seed=int(seed), n_logs=n)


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


# -- registry and specs ---------------------------------------------------------------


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
        hm = hm.rotated90(_quarter_turns(deg)) if deg else hm
        return hm.resampled(resolution) if resolution is not None else hm
    boards = [_load_item(item, terrain_dir) for item, _ in items]
    course = compose(boards, [deg for _, deg in items], gap=gap, resolution=resolution)
    course.meta["spec"] = spec
    return course
