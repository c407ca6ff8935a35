"""The height map: heights on a rectilinear grid, bilinear interpolation and the
transformations of a board (rotate, shift, crop, resample, replace a region).

Layout (docs/terrain.md): `z[i, j]` is the height at `(x[j], y[i])`, metres, world frame.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from common.errors import TerrainError

from .files import read_board, write_npz

log = logging.getLogger(__name__)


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


def regular_axis(lo, hi, resolution):
    """Samples from lo to hi inclusive, spacing as close to `resolution` as divides the span."""
    n = max(2, int(round((hi - lo) / resolution)) + 1)
    return np.linspace(lo, hi, n)


def resolution_pair(resolution):
    if np.ndim(resolution) == 0:
        rx = ry = float(resolution)
    else:
        rx, ry = (float(r) for r in resolution)
    if not (rx > 0 and ry > 0 and np.isfinite(rx) and np.isfinite(ry)):
        raise TerrainError(f"resolution must be positive and finite, got {resolution!r}")
    return rx, ry


def quarter_turns(degrees):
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
        x, y, z, name, meta = read_board(path)
        x, y, z = _validate(x, y, z, str(path))
        meta = dict(meta)
        meta.setdefault("source", str(path))
        log.debug("loaded terrain %s: %d x %d samples", path, x.size, y.size)
        return cls(x, y, z, name=name, meta=meta)

    def save(self, path, dtype=np.float64) -> Path:
        """Write the map as compressed `.npz` atomically; `dtype=np.float32` halves the size."""
        path = write_npz(Path(path), self.x, self.y, self.z, self.name, self.meta, dtype)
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
        rx, ry = resolution_pair(resolution)
        x = regular_axis(self.x[0], self.x[-1], rx)
        y = regular_axis(self.y[0], self.y[-1], ry)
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
