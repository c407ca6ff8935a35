"""Local height features of steps and the PCA space they are compared in (paper, section V).

A step's *local frame* has its origin at the centroid of the four foot positions at the
start of the step, its x axis from the XY centre of the rear feet to the XY centre of the
front feet, and its z axis parallel to the world z. Its *feature vector* is the terrain
height sampled on a regular grid around that origin in that frame, normalised to zero mean.

The grid (docs/transfer.md): 29 samples along the local x by 16 along the local y, spacing
0.012 m, centred on the origin: local x in (i - 14) * 0.012 for i = 0..28 (-0.168..0.168 m)
and local y in (j - 7.5) * 0.012 for j = 0..15 (-0.090..0.090 m). That is the paper's
0.35 m x 0.20 m window at 0.012 m, 464 values. A feature is stored row-major as [j, i]
(rows follow the local y, as the rows of a HeightMap follow the world y).

The PCA basis is data: built beforehand from feature vectors of whole boards at one
orientation, saved as `.npz` with its provenance (which boards, files, sha256, sampling),
and refused when its grid is not the grid of this code.
"""

from __future__ import annotations

import hashlib
import json
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from common.atomic import atomic_path
from common.config import REPO_ROOT
from common.errors import TrajlibError
from common.frames import LocalFrame
from common.terrain import HeightMap

log = logging.getLogger(__name__)


class PlannerError(TrajlibError):
    """Bad planner input: a PCA basis of another grid, a map smaller than a window, ..."""


#: The shipped basis (built by `trajlib planner pca` from data/boards).
DEFAULT_BASIS = REPO_ROOT / "data" / "pca" / "basis.npz"
BASIS_FORMAT = "trajlib-pca-basis"
BASIS_VERSION = 1


@dataclass(frozen=True)
class FeatureGrid:
    """The sampling grid of a feature vector, in the local frame (metres)."""

    nx: int = 29            # along the local x (the dog's forward direction)
    ny: int = 16            # along the local y
    spacing: float = 0.012

    @property
    def size(self) -> int:
        return self.nx * self.ny

    @property
    def u(self) -> np.ndarray:
        """Local x of the columns, centred on the origin."""
        return (np.arange(self.nx) - (self.nx - 1) / 2) * self.spacing

    @property
    def v(self) -> np.ndarray:
        """Local y of the rows, centred on the origin."""
        return (np.arange(self.ny) - (self.ny - 1) / 2) * self.spacing

    @property
    def half_extent(self) -> tuple[float, float]:
        """Distance from the origin to the outermost samples along local x and y."""
        return ((self.nx - 1) / 2 * self.spacing, (self.ny - 1) / 2 * self.spacing)

    def as_dict(self) -> dict:
        return {"nx": self.nx, "ny": self.ny, "spacing": self.spacing}


GRID = FeatureGrid()


def window_points(x, y, yaw, grid: FeatureGrid = GRID):
    """World XY of the grid samples for frames at (x, y, yaw) (arrays broadcast).

    Returns (X, Y) of shape (*frames, ny, nx).
    """
    x, y, yaw = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (x, y, yaw)))
    c, s = np.cos(yaw)[..., None, None], np.sin(yaw)[..., None, None]
    u, v = grid.u[None, :], grid.v[:, None]
    X = x[..., None, None] + c * u - s * v
    Y = y[..., None, None] + s * u + c * v
    return X, Y


def window_inside(hm: HeightMap, x, y, yaw, grid: FeatureGrid = GRID) -> np.ndarray:
    """True where every sample of the window at (x, y, yaw) lies on the map (broadcasts).

    The map is a rectangle, so the four corner samples decide. Both matchers use this one
    test on the same candidate centres, so they exclude the same candidates.
    """
    x, y, yaw = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (x, y, yaw)))
    hx, hy = grid.half_extent
    c, s = np.cos(yaw), np.sin(yaw)
    # Extreme offsets of the corners along world x and y.
    ex = np.abs(c) * hx + np.abs(s) * hy
    ey = np.abs(s) * hx + np.abs(c) * hy
    xmin, xmax, ymin, ymax = hm.extent
    return (x - ex >= xmin) & (x + ex <= xmax) & (y - ey >= ymin) & (y + ey <= ymax)


def raw_window(hm: HeightMap, x, y, yaw, grid: FeatureGrid = GRID) -> np.ndarray:
    """Bilinear heights of the windows at (x, y, yaw): shape (*frames, ny * nx)."""
    X, Y = window_points(x, y, yaw, grid)
    z = hm.height(X, Y)
    return np.asarray(z).reshape(*X.shape[:-2], grid.size)


def feature_vector(hm: HeightMap, frame: LocalFrame, grid: FeatureGrid = GRID) -> np.ndarray:
    """The zero-mean feature (ny * nx,) of `frame` on `hm` (row-major [local y, local x])."""
    w = raw_window(hm, frame.x, frame.y, frame.yaw, grid)
    return w - w.mean()


def check_map(hm: HeightMap, grid: FeatureGrid = GRID):
    """Raise PlannerError when no window at any yaw fits on the map."""
    xmin, xmax, ymin, ymax = hm.extent
    hx, hy = grid.half_extent
    if xmax - xmin < 2 * hx or ymax - ymin < 2 * hy:
        raise PlannerError(
            f"terrain '{hm.name}': map {xmax - xmin:.3f} m x {ymax - ymin:.3f} m is smaller than one "
            f"feature window ({2 * hx:.3f} m x {2 * hy:.3f} m); give a larger terrain")


def start_feature(hm: HeightMap, start_feet, grid: FeatureGrid = GRID):
    """(zero-mean feature, mean height) of a step starting on `start_feet` (4, 3) on `hm`, or
    None when its local frame cannot be formed or its window leaves the map."""
    from common.errors import FrameError
    from common.frames import stance_frame
    try:
        fr = stance_frame(start_feet)
    except FrameError:
        return None
    if not bool(window_inside(hm, fr.x, fr.y, fr.yaw, grid)):
        return None
    w = raw_window(hm, fr.x, fr.y, fr.yaw, grid)
    m = float(w.mean())
    return w - m, m


def basis_identity(basis: "PCABasis") -> dict:
    """What names a PCA basis in a library header: its file, hash and making."""
    path = basis.provenance.get("path", "")
    return {"path": _display_path(path), "sha256": _sha256(path) if path else None,
            "created": basis.provenance.get("created"), "n_components": basis.k}


def attach_features(library, terrain: HeightMap, basis: "PCABasis | None" = None,
                    grid: FeatureGrid = GRID) -> int:
    """Store every step's height feature on `terrain` (the one it was recorded on) in the
    library (format version 2), so that transfer needs that terrain no more. Steps whose
    window leaves the map keep none. Returns the number of steps given a feature."""
    basis = basis if basis is not None else PCABasis.load(grid=grid)
    basis.check_grid(grid)
    n = 0
    for st in library.steps:
        f = start_feature(terrain, st.start_feet, grid)
        st.feature, st.feature_mean = (None, float("nan")) if f is None else f
        n += f is not None
    library.feature_info = {"grid": grid.as_dict(), "basis": basis_identity(basis),
                            "terrain": str(terrain.meta.get("spec", terrain.name))}
    return n


def stored_grid(library) -> FeatureGrid | None:
    """The grid of a library's stored features, or None when it has none."""
    g = (library.feature_info or {}).get("grid")
    if not g:
        return None
    return FeatureGrid(int(g["nx"]), int(g["ny"]), float(g["spacing"]))


# ---------------------------------------------------------------- PCA basis


@dataclass
class PCABasis:
    """Orthonormal PCA components (k, n) of zero-mean features, with their provenance.

    `project(f)` gives the coordinates used for matching; the squared distance between two
    projections is the match score. The components are made orthogonal to the all-ones
    vector when built, so that a window's mean drops out of its projection (the fast
    matcher relies on that only for speed, not for correctness).
    """

    components: np.ndarray          # (k, n)
    mean: np.ndarray                # (n,) mean of the training features
    explained_variance: np.ndarray  # (k,) eigenvalues, m^2
    total_variance: float
    grid: FeatureGrid = GRID
    provenance: dict = field(default_factory=dict)

    @property
    def k(self) -> int:
        return self.components.shape[0]

    @property
    def explained_fraction(self) -> float:
        return float(self.explained_variance.sum() / self.total_variance) if self.total_variance > 0 else 1.0

    def project(self, features) -> np.ndarray:
        """Coordinates (..., k) of zero-mean features (..., n)."""
        f = np.asarray(features, dtype=float)
        if f.shape[-1] != self.components.shape[1]:
            raise PlannerError(f"feature of length {f.shape[-1]} for a PCA basis of length "
                               f"{self.components.shape[1]}")
        return (f - self.mean) @ self.components.T

    def check_grid(self, grid: FeatureGrid = GRID):
        if self.grid != grid or self.components.shape[1] != grid.size:
            raise PlannerError(
                f"PCA basis '{self.provenance.get('path', '?')}' is for a {self.grid.nx} x {self.grid.ny} "
                f"grid at {self.grid.spacing} m ({self.components.shape[1]} values), the features here "
                f"are {grid.nx} x {grid.ny} at {grid.spacing} m; rebuild it with `trajlib planner pca`")

    # -- files ------------------------------------------------------------------

    def save(self, path) -> Path:
        path = Path(path)
        if path.suffix != ".npz":
            raise PlannerError(f"{path}: a PCA basis file must end in .npz")
        header = {"format": BASIS_FORMAT, "version": BASIS_VERSION, "grid": self.grid.as_dict(),
                  "provenance": self.provenance}
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as f:
                np.savez_compressed(f, header=np.array(json.dumps(header, sort_keys=True)),
                                    components=self.components, mean=self.mean,
                                    explained_variance=self.explained_variance,
                                    total_variance=np.array(self.total_variance))
        log.info("wrote PCA basis %s (%d components, %.1f %% of the variance)",
                 path, self.k, 100 * self.explained_fraction)
        return path

    @staticmethod
    def load(path=None, grid: FeatureGrid = GRID) -> "PCABasis":
        path = Path(path) if path is not None else DEFAULT_BASIS
        if not path.is_file():
            raise PlannerError(f"PCA basis {path} not found; build one with `trajlib planner pca --out {path}`")
        try:
            with np.load(path, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
            header = json.loads(str(data["header"]))
        except Exception as e:  # zip, JSON, missing key: all mean "not a basis file"
            raise PlannerError(f"{path}: not a readable PCA basis file ({type(e).__name__}: {e})") from None
        if header.get("format") != BASIS_FORMAT or header.get("version") != BASIS_VERSION:
            raise PlannerError(f"{path}: format {header.get('format')!r} version {header.get('version')}, "
                               f"expected {BASIS_FORMAT!r} version {BASIS_VERSION}")
        missing = [k for k in ("components", "mean", "explained_variance", "total_variance") if k not in data]
        if missing:
            raise PlannerError(f"{path}: missing arrays {missing}")
        g = header.get("grid", {})
        try:
            bgrid = FeatureGrid(int(g["nx"]), int(g["ny"]), float(g["spacing"]))
        except (KeyError, TypeError, ValueError):
            raise PlannerError(f"{path}: header has no valid grid (nx, ny, spacing)") from None
        prov = dict(header.get("provenance", {}))
        prov["path"] = str(path)
        basis = PCABasis(np.asarray(data["components"], float), np.asarray(data["mean"], float),
                         np.asarray(data["explained_variance"], float), float(data["total_variance"]),
                         bgrid, prov)
        if basis.components.ndim != 2 or basis.mean.shape != (basis.components.shape[1],):
            raise PlannerError(f"{path}: components {basis.components.shape} and mean {basis.mean.shape} disagree")
        basis.check_grid(grid)
        return basis


def board_features(hm: HeightMap, stride: float = 0.012, grid: FeatureGrid = GRID) -> np.ndarray:
    """Zero-mean features (m, n) of windows at yaw 0 every `stride` metres over the board."""
    check_map(hm, grid)
    hx, hy = grid.half_extent
    xmin, xmax, ymin, ymax = hm.extent
    xs = np.arange(xmin + hx, xmax - hx + 1e-12, stride)
    ys = np.arange(ymin + hy, ymax - hy + 1e-12, stride)
    X, Y = np.meshgrid(xs, ys)
    w = raw_window(hm, X.ravel(), Y.ravel(), 0.0, grid)
    return w - w.mean(axis=1, keepdims=True)


def _display_path(path) -> str:
    """A board's file relative to the checkout when inside it, so the provenance travels."""
    if not path:
        return ""
    try:
        return str(Path(path).resolve().relative_to(REPO_ROOT))
    except ValueError:
        return str(path)


def _sha256(path) -> str | None:
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError:
        return None


def build_basis(boards, n_components: int | None = 32, variance: float | None = None,
                stride: float = 0.012, grid: FeatureGrid = GRID, note: str = "") -> PCABasis:
    """PCA of the features of `boards` (HeightMaps, one orientation each).

    Keeps `n_components` (the paper's 32) or, with `variance`, the fewest components whose
    eigenvalues sum to that fraction of the total (both: the smaller of the two).
    """
    boards = list(boards)
    if not boards:
        raise PlannerError("build_basis: no boards given")
    feats = np.concatenate([board_features(b, stride, grid) for b in boards])
    mean = feats.mean(axis=0)
    # Eigenvectors of the covariance (n x n, small), largest eigenvalue first.
    centred = feats - mean
    eig, vec = np.linalg.eigh(centred.T @ centred / max(len(feats) - 1, 1))
    eig, vt = np.clip(eig[::-1], 0.0, None), vec[:, ::-1].T
    total = float(eig.sum())
    k = vt.shape[0] if n_components is None else min(int(n_components), vt.shape[0])
    if variance is not None:
        if not 0 < variance <= 1:
            raise PlannerError(f"variance fraction must be in (0, 1], got {variance}")
        cum = np.cumsum(eig) / total if total > 0 else np.ones_like(eig)
        k = min(k, int(np.searchsorted(cum, variance - 1e-12) + 1))
    if k < 1:
        raise PlannerError("build_basis: no components to keep")
    comps = vt[:k].copy()
    # Features are zero-mean, so the components already are orthogonal to ones up to
    # rounding; make it exact and keep them orthonormal.
    ones = np.ones(grid.size) / np.sqrt(grid.size)
    comps -= np.outer(comps @ ones, ones)
    q, r = np.linalg.qr(comps.T)
    comps = (q * np.sign(np.diag(r))).T
    prov = {
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "boards": [{"name": b.name, "source": _display_path(b.meta.get("source", "")),
                    "sha256": _sha256(b.meta["source"]) if b.meta.get("source") else None,
                    "shape": list(b.shape)} for b in boards],
        "orientation": "yaw 0 (one orientation per board, as in the paper)",
        "stride": stride, "n_features": int(len(feats)), "n_components": int(k),
        "requested_components": n_components, "requested_variance": variance,
        "explained_fraction": float(eig[:k].sum() / total) if total > 0 else 1.0,
        "note": note,
    }
    basis = PCABasis(comps, mean, eig[:k].copy(), total, grid, prov)
    log.info("PCA basis from %d boards, %d features: %d components, %.1f %% of the variance",
             len(boards), len(feats), k, 100 * basis.explained_fraction)
    return basis
