"""Library transfer (paper, section V): place each step where the new terrain looks the same.

For every step of a source library, its feature (the terrain around its local frame on the
terrain it was recorded on, see features.py; stored with the step in a version 2 library, so
that terrain is needed only for steps without one) is projected into the PCA space. Candidate
local frames are laid over the whole new map (a lattice of positions at each yaw within
pi/4 of +x) and projected the same way. Each step goes to the candidate at the smallest
squared distance, unless that distance is above a threshold; then every state of the step
is expressed in its own local frame and put back into the world through the matched one.

Candidates (docs/transfer.md): for each yaw theta in {k * yaw_step, |k * yaw_step| <=
yaw_limit} the centres form a square lattice of spacing xy_step turned by theta about the
map centre, `c = centre + R(theta) (a, b) * xy_step` for integers a, b; a candidate whose
window is not wholly on the map is excluded. Aligning the lattice with the yaw is what lets
the fast matcher share samples between windows.

Two matchers produce the same candidates and the same projections:

- `reference_candidates` samples every candidate's 464 heights from the map (clear, slow);
- `fast_candidates` resamples the map once per yaw onto a grid aligned with that yaw whose
  spacing g divides both the feature spacing (0.012 m) and xy_step (g = 0.012 m for the
  default 1.2 cm, shifted half a spacing along y; 0.002 m for 1 cm),
  with the same bilinear interpolation of the original map, so every window of every
  candidate is a strided sub-array of that grid; all projections of one yaw are then one
  matrix product (the correlation of the rotated map with each basis vector as a 29 x 16
  kernel, evaluated only where candidates are). The per-window mean is one more kernel, so
  the result is exact for any basis, and the mean drops out when the basis is orthogonal
  to the all-ones vector.

`transfer` finds the best matches with `fast_best_matches`: `fast_candidates`' result bit
for bit, from a float32 screen of every candidate (kept per terrain: it does not depend on
the library) and float64 only for the few candidates that can win.
"""

from __future__ import annotations

import contextlib
import ctypes
import hashlib
import logging
import math
import os
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Callable, Iterator, NamedTuple, Sequence

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from common.errors import FrameError
from common.frames import LocalFrame, Pose, stance_frame
from common.library import Library, Step
from common.terrain import HeightMap

from .features import (GRID, FeatureGrid, PCABasis, PlannerError, check_map, raw_window,
                       stored_grid, window_inside, window_points)

log = logging.getLogger(__name__)

#: Default match threshold on the squared PCA distance, m^2 (sum over 464 samples), for
#: refined matches: an RMS height difference over the window of sqrt(0.005 / 464) = 3.3 mm.
#: Chosen from the scores of true matches (at most 7e-4) and of unrelated boards (at least
#: 0.010), see docs/transfer.md.
DEFAULT_THRESHOLD = 0.005
#: Without refinement a true match is off the lattice by up to half a step and scores up
#: to ~0.024 (same data): this default applies then.
DEFAULT_THRESHOLD_LATTICE = 0.03
#: Tie tolerance on distances (m^2): candidates this close to the best are equally good
#: (flat ground), and the one nearest the step's own pose wins, in both matchers alike.
TIE_ABS, TIE_REL = 1e-12, 1e-9
#: With refinement, lattice minima up to this many thresholds are kept for the multi-match
#: search: on the lattice a true match scores up to ~5 times the default threshold.
LATTICE_SLACK = 6.0


@dataclass(frozen=True)
class CandidateSpec:
    """Where candidate local frames are laid on the new map.

    xy_step defaults to the feature grid's spacing: the fast matcher's rotated grid is then
    the feature grid itself, sampled once per point (docs/transfer.md, Candidates)."""

    xy_step: float = 0.012
    yaw_step: float = float(np.radians(5.0))
    yaw_limit: float = float(np.pi / 4)

    def __post_init__(self):
        if not (self.xy_step > 0 and self.yaw_step > 0 and 0 <= self.yaw_limit <= np.pi):
            raise PlannerError(f"candidate steps must be positive and the yaw limit in [0, pi]: {self}")

    def yaws(self) -> np.ndarray:
        k = int(np.floor(self.yaw_limit / self.yaw_step + 1e-9))
        return np.arange(-k, k + 1) * self.yaw_step

    def as_dict(self) -> dict:
        return {"xy_step": self.xy_step, "yaw_step": self.yaw_step, "yaw_limit": self.yaw_limit}


@dataclass
class CandidateBlock:
    """The valid candidates of one yaw: lattice indices, centres, window means, projections."""

    yaw: float
    a: np.ndarray
    b: np.ndarray
    x: np.ndarray
    y: np.ndarray
    mean: np.ndarray        # mean window height (sets the z of a matched frame)
    proj: np.ndarray        # (n, k) PCA coordinates

    def __len__(self):
        return len(self.a)


@dataclass
class Match:
    """One placement of a source step on the new map."""

    x: float
    y: float
    yaw: float
    score: float            # squared PCA distance, m^2
    mean: float             # mean height of the matched window

    @property
    def rms(self) -> float:
        """Score as an RMS height difference over the window, metres."""
        return float(np.sqrt(max(self.score, 0.0) / GRID.size))


# ---------------------------------------------------------------- candidates


def lattice(hm: HeightMap, spec: CandidateSpec, yaw: float, grid: FeatureGrid = GRID):
    """Valid lattice indices (a, b) and centres (x, y) of the candidates at `yaw`.

    Per lattice row b the range of a whose centre keeps the window on the map is an
    interval (the map is a rectangle); it is widened by one and the exact test
    `window_inside` decides, so both matchers see exactly the same candidates.
    """
    xmin, xmax, ymin, ymax = hm.extent
    xc, yc = (xmin + xmax) / 2, (ymin + ymax) / 2
    hx, hy = grid.half_extent
    c, s = np.cos(yaw), np.sin(yaw)
    ex, ey = abs(c) * hx + abs(s) * hy, abs(s) * hx + abs(c) * hy
    n = int(np.ceil(np.hypot(xmax - xmin, ymax - ymin) / 2 / spec.xy_step)) + 1
    b = np.arange(-n, n + 1)
    step = spec.xy_step
    lo, hi = np.full(b.size, -float(n)), np.full(b.size, float(n))
    # x = xc + c a step - s b step in [xmin + ex, xmax - ex]; y = yc + s a step + c b step likewise.
    for coef, base, bmin, bmax in ((c, xc - s * b * step, xmin + ex, xmax - ex),
                                   (s, yc + c * b * step, ymin + ey, ymax - ey)):
        if abs(coef) < 1e-12:
            bad = (base < bmin - 1e-9) | (base > bmax + 1e-9)
            hi[bad] = lo[bad] - 1
            continue
        e1, e2 = (bmin - base) / (coef * step), (bmax - base) / (coef * step)
        lo = np.maximum(lo, np.minimum(e1, e2))
        hi = np.minimum(hi, np.maximum(e1, e2))
    lo, hi = np.floor(lo).astype(np.intp) - 1, np.ceil(hi).astype(np.intp) + 1
    count = np.maximum(hi - lo + 1, 0)
    B = np.repeat(b, count)
    A = np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count) + np.repeat(lo, count)
    x, y = lattice_centres(hm, spec, yaw, A, B)
    ok = window_inside(hm, x, y, yaw, grid)
    return A[ok], B[ok], x[ok], y[ok]


def lattice_centres(hm, spec, yaw, a, b):
    xmin, xmax, ymin, ymax = hm.extent
    xc, yc = (xmin + xmax) / 2, (ymin + ymax) / 2
    c, s = np.cos(yaw), np.sin(yaw)
    xi, eta = np.asarray(a) * spec.xy_step, np.asarray(b) * spec.xy_step
    return xc + c * xi - s * eta, yc + s * xi + c * eta


def count_candidates(hm, spec=CandidateSpec(), grid=GRID) -> int:
    return int(sum(len(lattice(hm, spec, yaw, grid)[0]) for yaw in spec.yaws()))


def reference_candidates(hm: HeightMap, basis: PCABasis, spec: CandidateSpec = CandidateSpec(),
                         chunk: int = 4096) -> Iterator[CandidateBlock]:
    """Candidates by direct sampling: each window's 464 heights, minus their mean, projected."""
    grid = basis.grid
    check_map(hm, grid)
    for yaw in spec.yaws():
        a, b, x, y = lattice(hm, spec, yaw, grid)
        means, projs = [], []
        for k in range(0, len(a), chunk):
            w = raw_window(hm, x[k:k + chunk], y[k:k + chunk], yaw, grid)
            m = w.mean(axis=1)
            means.append(m)
            projs.append(basis.project(w - m[:, None]))
        mean = np.concatenate(means) if means else np.zeros(0)
        proj = np.concatenate(projs) if projs else np.zeros((0, basis.k))
        yield CandidateBlock(float(yaw), a, b, x, y, mean, proj)


class Subgrid(NamedTuple):
    """The rotated grid of the fast matcher for one feature grid and lattice step: spacing
    g = spacing / q, the lattice step m g; grid point (kx, ky) at centre + R(yaw) ((kx + hx) g,
    (ky + hy) g); the window of lattice point (a, b) starts at grid point (a m - ox, b m - oy).

    hx (hy) is 1/2 where the window has an even number of samples along x (y) and q is odd:
    its centre, a lattice point, then falls midway between samples, and the grid is shifted
    by half a spacing so that the samples are on it."""

    q: int
    m: int
    ox: int
    oy: int
    hx: float
    hy: float


def _commensurate(step: float, grid: FeatureGrid, max_q: int = 120) -> Subgrid | None:
    """The coarsest `Subgrid` with step = m g and spacing = q g (None if q > max_q)."""
    for q in range(1, max_q + 1):
        m = step * q / grid.spacing
        if m >= 0.5 and abs(m - round(m)) < 1e-6:
            ox, oy = -(-q * (grid.nx - 1) // 2), -(-q * (grid.ny - 1) // 2)      # ceil
            return Subgrid(q, int(round(m)), ox, oy, ox - q * (grid.nx - 1) / 2, oy - q * (grid.ny - 1) / 2)
    return None


def fast_candidates(hm: HeightMap, basis: PCABasis, spec: CandidateSpec = CandidateSpec(),
                    workers: int | None = None) -> Iterator[CandidateBlock]:
    """The same candidates as `reference_candidates`, from one resampled grid per yaw.

    Yaws are independent; `workers` threads (default: the number of cores, at most 4)
    work on them at once, since NumPy releases the GIL in the sampling and the products.
    Blocks come out in yaw order whatever the number of workers.
    """
    grid = basis.grid
    check_map(hm, grid)
    kernels, c_ones, c_mu = _projection_kernels(basis)          # exact whatever the basis
    sub = _commensurate(spec.xy_step, grid)
    if sub is None:
        log.warning("xy_step %g is not commensurate with the feature spacing %g: the fast matcher "
                    "samples every window directly (still exact, not faster)", spec.xy_step, grid.spacing)

    sampler = Sampler(hm)

    def block(yaw):
        a, b, x, y = lattice(hm, spec, yaw, grid)
        if len(a) == 0:
            return CandidateBlock(float(yaw), a, b, x, y, np.zeros(0), np.zeros((0, basis.k)))
        if sub is None:
            out = _windows(sampler, x, y, yaw, grid) @ kernels
        else:
            out = _lattice_products(hm, sampler, spec, yaw, a, b, sub, grid, kernels)
        mean = out[:, -1]
        proj = out[:, :-1] - mean[:, None] * c_ones - c_mu
        return CandidateBlock(float(yaw), a, b, x, y, mean.copy(), proj)

    yield from _map_ahead(block, spec.yaws(), workers)


def _map_ahead(fn, items, workers: int | None = None, ahead: int | None = None) -> Iterator:
    """fn(item) for each item, in order, on `workers` threads (default: the cores, at most 4).

    At most `ahead` (default `workers`) results are ahead of the consumer, so memory stays
    a few blocks whatever the yaw count; `items` is pulled on the calling thread, so it may
    itself be such a map (candidates made on one pool, reduced on another). With small
    results, a larger `ahead` keeps every thread busy while the oldest item is still running.
    """
    workers = min(4, os.cpu_count() or 1) if workers is None else max(1, int(workers))
    if workers == 1:
        yield from map(fn, items)
        return
    items = iter(items)
    with ThreadPoolExecutor(max_workers=workers) as pool:
        pending = [pool.submit(fn, it) for _, it in zip(range(max(workers, ahead or 0)), items)]
        while pending:
            done = pending.pop(0).result()
            pending.extend(pool.submit(fn, it) for _, it in zip(range(1), items))
            yield done


#: Points per pass of the bilinear sampler: large enough that NumPy's per-call cost is
#: small, small enough that the temporaries stay near the cache. They live in buffers
#: (`_Work`) made once per sampling call: as fresh arrays above glibc's 128 KiB mmap
#: threshold each was an mmap whose page faults made sampling 2.5 x slower.
SAMPLE_CHUNK = 32_000
#: Bytes of windows gathered per matrix product (`_window_chunk`): 64 float32 windows or
#: 32 float64 ones, in the cache and under the mmap threshold.
WINDOW_BYTES = 120_000
#: Windows per product in `chunked_project` (16 x 464 float64: 58 KiB).
PROJECT_CHUNK = 16


class Sampler:
    """HeightMap.height, or for a regular grid the same bilinear formula without its fix-ups.

    Both interpolate between the same four samples with the same weights; on a regular
    axis (every board and course the project makes) the results agree to ~1e-14 m. The
    lean form works in chunks of SAMPLE_CHUNK points, whose temporaries stay in the
    cache, and the rotated grids of the fast matcher give it fractional indices directly
    (`at`): several times faster than `height` on the millions of points of the fast
    matcher and of refinement.
    """

    def __init__(self, hm: HeightMap, offset: float = 0.0):
        """offset: subtracted from every height (the float32 screen samples z - z0)."""
        x, y = hm.x, hm.y
        self.hm, self.nx, self.ny = hm, x.size, y.size
        self.x0, self.y0 = float(x[0]), float(y[0])
        dx, dy = (x[-1] - x[0]) / (self.nx - 1), (y[-1] - y[0]) / (self.ny - 1)
        self.idx, self.idy = 1.0 / dx, 1.0 / dy
        self.regular = bool(np.max(np.abs(x - (x[0] + dx * np.arange(self.nx)))) < 1e-9 * dx
                            and np.max(np.abs(y - (y[0] + dy * np.arange(self.ny)))) < 1e-9 * dy)
        self.zf = hm.z.ravel() - offset if offset else hm.z.ravel()
        # The cell's other corners as views: zf[k + 1] is take(zf1, k), with no pass over k.
        self.zf1, self.zfn, self.zfn1 = self.zf[1:], self.zf[self.nx:], self.zf[self.nx + 1:]

    def __call__(self, X, Y) -> np.ndarray:
        """Heights at world (X, Y) (arrays broadcast)."""
        if not self.regular:
            return self.hm.height(X, Y)
        X, Y = np.broadcast_arrays(np.asarray(X, dtype=float), np.asarray(Y, dtype=float))
        shape = X.shape
        X, Y = X.ravel(), Y.ravel()
        out = np.empty(X.size)
        work = _work(min(X.size, SAMPLE_CHUNK))
        for k in range(0, X.size, SAMPLE_CHUNK):
            sl = slice(k, k + SAMPLE_CHUNK)
            fx = np.subtract(X[sl], self.x0, out=work.fx[:len(X[sl])])
            fx *= self.idx
            fy = np.subtract(Y[sl], self.y0, out=work.fy[:len(fx)])
            fy *= self.idy
            self.at(fx, fy, out[sl], work)
        return out.reshape(shape)

    def at(self, fx: np.ndarray, fy: np.ndarray, out: np.ndarray, work: _Work | None = None) -> None:
        """Heights at fractional indices (fx along x, fy along y; overwritten) into `out`;
        `work`: buffers for the temporaries (`_work`), at least fx.size long."""
        nx, ny, zf = self.nx, self.ny, self.zf
        ix, k, lo, hi, up = (work or _work(fx.size)).views(fx.shape)
        # Clamped to the map like `height` (np.maximum / np.minimum: np.clip's wrapper
        # costs more than the arithmetic on a chunk).
        np.maximum(fx, 0.0, out=fx)
        np.minimum(fx, nx - 1, out=fx)
        np.maximum(fy, 0.0, out=fy)
        np.minimum(fy, ny - 1, out=fy)
        np.copyto(ix, fx, casting="unsafe")          # = astype(np.intp): truncation
        np.minimum(ix, nx - 2, out=ix)
        np.copyto(k, fy, casting="unsafe")
        np.minimum(k, ny - 2, out=k)
        fx -= ix
        fy -= k
        k *= nx
        k += ix
        np.take(zf, k, mode="clip", out=lo)          # k is in bounds: clip changes nothing
        np.take(self.zf1, k, mode="clip", out=hi)
        hi -= lo
        hi *= fx
        lo += hi
        np.take(self.zfn1, k, mode="clip", out=up)
        np.take(self.zfn, k, mode="clip", out=hi)
        up -= hi
        up *= fx
        up += hi
        up -= lo
        up *= fy
        np.add(up, lo, out=out)

    def _cell_corners(self, fx, fy, work):
        """For `at_inside` and `at_inside_grad`: the cells' flat indices k (fx and fy become the
        fractions within the cell), the lower corners z[k] and z[k + 1] in two of the work
        buffers and a third buffer free; without clamps, as both want."""
        ix, k, lo, hi, up = (work or _work(fx.size)).views(fx.shape)
        np.copyto(ix, fx, casting="unsafe")          # = astype(np.intp): truncation
        np.copyto(k, fy, casting="unsafe")
        fx -= ix
        fy -= k
        k *= self.nx
        k += ix
        np.take(self.zf, k, mode="clip", out=lo)
        np.take(self.zf1, k, mode="clip", out=hi)
        return k, lo, hi, up

    def at_inside(self, fx: np.ndarray, fy: np.ndarray, out: np.ndarray, work: _Work | None = None) -> None:
        """`at` without the clamps, for the rotated grids: a third fewer passes.

        Where 0 <= fx < nx - 1 and 0 <= fy < ny - 1 this is `at`'s arithmetic, bit for bit;
        on the last column or row (fx = nx - 1) it takes the sample itself where `at`
        interpolates to it from the cell before (equal to a rounding). Points off the map
        get meaningless values, harmless since no valid window uses them (see
        `_rotated_grid`); take(mode="clip") keeps every index in bounds.
        """
        k, lo, hi, up = self._cell_corners(fx, fy, work)
        hi -= lo
        hi *= fx
        lo += hi
        np.take(self.zfn1, k, mode="clip", out=up)
        np.take(self.zfn, k, mode="clip", out=hi)
        up -= hi
        up *= fx
        up += hi
        up -= lo
        up *= fy
        np.add(up, lo, out=out)

    def at_inside_grad(self, fx: np.ndarray, fy: np.ndarray, out: np.ndarray, gx: np.ndarray, gy: np.ndarray,
                       work: _Work | None = None) -> None:
        """`at_inside` and the interpolant's derivatives along x and y (per metre) at the same
        points: into out, gx and gy (fx and fy are overwritten)."""
        k, lo, hi, up = self._cell_corners(fx, fy, work)
        hi -= lo                                     # z10 - z00
        np.take(self.zfn1, k, mode="clip", out=up)
        np.take(self.zfn, k, mode="clip", out=gy)
        up -= gy                                     # z11 - z01
        # d/dfx = (1 - fy) (z10 - z00) + fy (z11 - z01)
        np.subtract(up, hi, out=gx)
        gx *= fy
        gx += hi
        gx *= self.idx
        hi *= fx
        lo += hi                                     # the lower edge at fx
        up *= fx
        up += gy                                     # the upper edge at fx
        np.subtract(up, lo, out=gy)                  # d/dfy
        np.multiply(gy, fy, out=out)
        out += lo
        gy *= self.idy


@dataclass
class _Work:
    """Buffers for a sampling pass (`Sampler.at`): allocated once per call of the matcher's
    samplers rather than once per chunk, so that chunks can be large without each
    temporary being a fresh mmap (glibc's threshold is 128 KiB) and its page faults."""

    ix: np.ndarray
    k: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    up: np.ndarray
    fx: np.ndarray          # for the callers' fractional indices
    fy: np.ndarray

    def views(self, shape):
        n = int(np.prod(shape))
        return tuple(a[:n].reshape(shape) for a in (self.ix, self.k, self.lo, self.hi, self.up))


def _work(n: int) -> _Work:
    return _Work(np.empty(n, np.intp), np.empty(n, np.intp), *(np.empty(n) for _ in range(5)))


def chunked_project(basis: PCABasis, w: np.ndarray) -> np.ndarray:
    """basis.project(w), as the matcher and refinement compute it: in small products (of
    PROJECT_CHUNK windows: the centred copy stays in the cache and under glibc's mmap
    threshold). Other kernels round differently: results agree with `project` to ~1e-17."""
    w = w.reshape(-1, w.shape[-1])
    if w.shape[-1] != basis.components.shape[1]:
        return basis.project(w)             # its error message
    out = np.empty((len(w), basis.k))
    CT = np.ascontiguousarray(basis.components.T)
    ch = PROJECT_CHUNK
    for k in range(0, len(w), ch):
        np.matmul(w[k:k + ch] - basis.mean, CT, out=out[k:k + ch])
    return out


#: one_blas_thread's nesting depth and the thread counts it restores; the OpenBLAS found.
_BLAS_LOCK = threading.Lock()
_BLAS_STATE: dict = {"depth": 0, "saved": []}
_BLAS_LIBS: list | None = None


@contextlib.contextmanager
def one_blas_thread():
    """Run the block with OpenBLAS on the calling thread only (nests; other BLAS: no effect).

    The matcher's products are small and already spread over its own threads; OpenBLAS
    still hands even 100 000 multiply-adds to its threads, which then spin waiting for
    more: on the shared two-core machine that doubled the transfer's CPU time and, with
    the matcher's threads fighting them, its wall time (measured: 1.4 s of CPU against
    0.8 s with one BLAS thread, same results).
    """
    libs = _openblas_libs()
    with _BLAS_LOCK:
        if _BLAS_STATE["depth"] == 0:
            _BLAS_STATE["saved"] = [(lib_set, lib_get()) for lib_get, lib_set in libs]
            for lib_set, _ in _BLAS_STATE["saved"]:
                lib_set(1)
        _BLAS_STATE["depth"] += 1
    try:
        yield
    finally:
        with _BLAS_LOCK:
            _BLAS_STATE["depth"] -= 1
            if _BLAS_STATE["depth"] == 0:
                for lib_set, n in _BLAS_STATE["saved"]:
                    lib_set(n)


def blas_thread_counts() -> list[int]:
    """The thread count of every OpenBLAS loaded in this process (empty: none found), as
    `one_blas_thread` sets and restores them."""
    return [get() for get, _ in _openblas_libs()]


def _openblas_libs() -> list:
    """(get, set) thread-count functions of every OpenBLAS loaded in this process (numpy's,
    scipy's), found by name in /proc/self/maps; empty where there is none or no /proc."""
    global _BLAS_LIBS
    if _BLAS_LIBS is None:
        found = []
        try:
            with open("/proc/self/maps") as f:
                paths = sorted({ln.split()[-1] for ln in f if "openblas" in ln.lower() and ".so" in ln})
        except OSError:
            paths = []
        names = [(f"{p}_get_num_threads{x}", f"{p}_set_num_threads{x}")
                 for p in ("scipy_openblas", "openblas") for x in ("64_", "")]
        for path in paths:
            try:
                lib = ctypes.CDLL(path)
            except OSError:
                continue
            for get_name, set_name in names:
                if hasattr(lib, get_name) and hasattr(lib, set_name):
                    get, put = getattr(lib, get_name), getattr(lib, set_name)
                    get.restype, put.argtypes = ctypes.c_int, [ctypes.c_int]
                    found.append((get, put))
                    break
        _BLAS_LIBS = found
    return _BLAS_LIBS


#: Multiply-adds per product in `chunked_products` and `chunked_project`: products this small
#: keep their operands in the cache. (They were meant to stay below OpenBLAS's threading threshold
#: too, but this build threads far smaller ones: `one_blas_thread` sees to that.)
BLAS_MNK = 900_000


def chunked_products(A: np.ndarray, P: np.ndarray) -> np.ndarray:
    """A @ P.T, the matcher's distance products, (len(A), len(P)), as (P rows) @ A.T products of
    at most BLAS_MNK multiply-adds (see there), both operands C-ordered (the layout OpenBLAS's
    small kernels take)."""
    out = np.empty((len(A), len(P)), dtype=np.result_type(A, P))
    AT = np.ascontiguousarray(A.T)
    ch = max(1, BLAS_MNK // max(A.size, 1) // ROW_PAD) * ROW_PAD
    buf = np.empty((min(ch, len(P)), len(A)), dtype=out.dtype)
    for k in range(0, len(P), ch):
        part = P[k:k + ch]
        rows_product(part, AT, buf[:len(part)])
        out[:, k:k + len(part)] = buf[:len(part)].T
    return out


def _windows(sampler, x, y, yaw, grid: FeatureGrid):
    """`raw_window` through `sampler`: heights (*frames, ny * nx) of the windows at (x, y, yaw).

    Frames go SAMPLE_CHUNK points at a time, from their sample points to their heights, so
    that no full-size temporary leaves the cache; each point gets `window_points`' and
    `Sampler`'s arithmetic, bit for bit (cos and sin over all frames at once, as there).
    """
    x, y, yaw = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (x, y, yaw)))
    shape = x.shape
    if not sampler.regular:
        X, Y = window_points(x, y, yaw, grid)
        return sampler(X, Y).reshape(*shape, grid.size)
    x, y = x.ravel(), y.ravel()
    c, s = np.cos(yaw).ravel(), np.sin(yaw).ravel()
    u, v = grid.u[None, :], grid.v[:, None]
    out = np.empty((x.size, grid.size))
    for sl, work in _frame_chunks(x.size, grid):
        cc, ss = c[sl, None, None], s[sl, None, None]
        m = len(cc) * grid.size
        fx = np.subtract(x[sl, None, None] + cc * u, ss * v, out=work.fx[:m].reshape(-1, grid.ny, grid.nx))
        fx -= sampler.x0
        fx *= sampler.idx
        fy = np.add(y[sl, None, None] + ss * u, cc * v, out=work.fy[:m].reshape(fx.shape))
        fy -= sampler.y0
        fy *= sampler.idy
        sampler.at(fx, fy, out[sl].reshape(fx.shape), work)
    return out.reshape(*shape, grid.size)


def _frame_chunks(n: int, grid: FeatureGrid):
    """(slice, work buffers) over n frames, SAMPLE_CHUNK sample points at a time, the buffers
    allocated once for all the chunks."""
    step = max(1, SAMPLE_CHUNK // grid.size)
    work = _work(min(n, step) * grid.size)
    for k in range(0, n, step):
        yield slice(k, k + step), work


def _frame_windows(sampler, x, y, yaw, grid: FeatureGrid):
    """Heights (*frames, ny * nx) of the windows at (x, y, yaw), for refinement: `_windows`'
    bilinear interpolation with the fractional map indices affine in the grid offsets (one
    pass each) and without the clamps (`Sampler.at_inside`). A window on the map gets
    `_windows`' heights to a rounding; one off it gets meaningless values (refinement
    discards those moves). Elementwise, so a window's heights do not depend on the others."""
    x, y, yaw = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (x, y, yaw)))
    if not sampler.regular:
        return _windows(sampler, x, y, yaw, grid)
    shape = x.shape
    x, y, yaw = x.ravel(), y.ravel(), yaw.ravel()
    c, s = np.cos(yaw), np.sin(yaw)
    out = np.empty((x.size, grid.ny, grid.nx))
    for sl, work in _frame_chunks(x.size, grid):
        fx, fy = _frame_indices(sampler, x[sl], y[sl], c[sl], s[sl], grid, work)
        sampler.at_inside(fx, fy, out[sl], work)
    return out.reshape(*shape, grid.size)


def _frame_indices(sampler, x, y, c, s, grid: FeatureGrid, work: _Work):
    """The fractional map indices (fx, fy), each (frames, ny, nx) in the work buffers, of the
    window samples of frames at (x, y) turned by (cos, sin) = (c, s): affine in the grid
    offsets, one pass each."""
    cc, ss = c[:, None, None], s[:, None, None]
    u, v = grid.u[None, None, :], grid.v[None, :, None]
    m = len(cc) * grid.size
    fx = np.add(((x - sampler.x0) * sampler.idx)[:, None, None] + (cc * sampler.idx) * u,
                (ss * -sampler.idx) * v, out=work.fx[:m].reshape(-1, grid.ny, grid.nx))
    fy = np.add(((y - sampler.y0) * sampler.idy)[:, None, None] + (ss * sampler.idy) * u,
                (cc * sampler.idy) * v, out=work.fy[:m].reshape(fx.shape))
    return fx, fy


#: Forward-difference steps (m, m, rad) of `_frame_windows_grad` on a map whose axes are not
#: regular: small against the map's cells, where the bilinear interpolant is linear.
SLOPE_STEPS = (1e-6, 1e-6, 1e-5)


def _frame_windows_grad(sampler, x, y, yaw, grid: FeatureGrid):
    """`_frame_windows` (frames (n,)) and the derivatives of every height with respect to the
    frame's x, y and yaw: (w, dw) of shapes (n, size) and (n, 3, size); the interpolant's
    slopes on a regular map, forward differences (SLOPE_STEPS) on another."""
    x, y, yaw = (np.asarray(a, dtype=float).ravel() for a in (x, y, yaw))
    if not sampler.regular:
        w = _frame_windows(sampler, x, y, yaw, grid)
        dw = np.stack([(_frame_windows(sampler, x + ex, y + ey, yaw + eq, grid) - w) / (ex + ey + eq)
                       for ex, ey, eq in np.diag(SLOPE_STEPS)], axis=1)
        return w, dw
    c, s = np.cos(yaw), np.sin(yaw)
    u, v = grid.u[None, None, :], grid.v[None, :, None]
    w = np.empty((x.size, grid.ny, grid.nx))
    dw = np.empty((x.size, 3, grid.ny, grid.nx))
    for sl, work in _frame_chunks(x.size, grid):
        fx, fy = _frame_indices(sampler, x[sl], y[sl], c[sl], s[sl], grid, work)
        cc, ss = c[sl, None, None], s[sl, None, None]
        gx, gy = dw[sl, 0], dw[sl, 1]
        sampler.at_inside_grad(fx, fy, w[sl], gx, gy, work)
        # A sample at (u, v) in the frame moves by (-s u - c v, c u - s v) per radian of yaw.
        np.add(gx * (-ss * u - cc * v), gy * (cc * u - ss * v), out=dw[sl, 2])
    return w.reshape(x.size, grid.size), dw.reshape(x.size, 3, grid.size)


def _rotated_grid(hm, sampler, yaw, g, kx0, kx1, ky0, ky1, dtype=np.float64, half=(0.0, 0.0)):
    """Z[ky - ky0, kx - kx0]: the map sampled at centre + R(yaw) (kx + hx, ky + hy) g where on
    the map (half = (hx, hy); computed in float64, stored as `dtype`).

    Rows are sampled in bands of about SAMPLE_CHUNK points, each over the smallest range
    of kx holding the on-map points of all its rows (a few points beyond the map get
    meaningless heights, `Sampler.at_inside`; no valid window uses them); the rest of Z
    stays zero.
    """
    xmin, xmax, ymin, ymax = hm.extent
    xc, yc = (xmin + xmax) / 2, (ymin + ymax) / 2
    ky = np.arange(ky0, ky1 + 1)
    c, s = np.cos(yaw), np.sin(yaw)
    hx, hy = half
    eta = (ky + hy) * g
    # Per row of the grid, the range of kx on the map: x and y each bound xi by a slab.
    lo = np.full(len(ky), float(kx0))
    hi = np.full(len(ky), float(kx1))
    tol = 1e-9
    for coef, base, bmin, bmax in ((c, xc - s * eta, xmin, xmax), (s, yc + c * eta, ymin, ymax)):
        if abs(coef) < 1e-15:
            continue
        e1, e2 = (bmin - tol - base) / (coef * g) - hx, (bmax + tol - base) / (coef * g) - hx
        lo = np.maximum(lo, np.minimum(e1, e2))
        hi = np.minimum(hi, np.maximum(e1, e2))
    lo, hi = np.ceil(lo - 1e-9).astype(np.intp), np.floor(hi + 1e-9).astype(np.intp)
    Z = np.zeros((len(ky), kx1 - kx0 + 1), dtype)
    width = max(int(np.max(hi - lo + 1, initial=1)), 1)
    band = max(1, SAMPLE_CHUNK // width)
    work = _work(band * (kx1 - kx0 + 1))
    for r0 in range(0, len(ky), band):
        r1 = min(r0 + band, len(ky))
        on = hi[r0:r1] >= lo[r0:r1]
        if not on.any():
            continue
        t0, t1 = int(lo[r0:r1][on].min()), int(hi[r0:r1][on].max())
        _grid_heights(hm, sampler, yaw, g, np.arange(t0, t1 + 1), ky[r0:r1, None],
                      Z[r0:r1, t0 - kx0:t1 - kx0 + 1], work, half)
    return Z


def _grid_heights(hm, sampler, yaw, g, kx, ky, out, work: _Work | None = None, half=(0.0, 0.0)) -> None:
    """Heights at the grid points centre + R(yaw) (kx + hx, ky + hy) g (kx, ky: integer arrays
    broadcasting to
    out's shape) into `out`: elementwise arithmetic, so a point gets the same value whatever
    the call (a band of `_rotated_grid` or the windows of `TerrainScreen.products`)."""
    xmin, xmax, ymin, ymax = hm.extent
    xc, yc = (xmin + xmax) / 2, (ymin + ymax) / 2
    c, s = np.cos(yaw), np.sin(yaw)
    xi, eta = (kx + half[0]) * g, (ky + half[1]) * g
    if sampler.regular:
        # Fractional map indices are affine in (kx, ky): the eta and xi terms are made on
        # their own (small) axes and summed into the full array in one pass each.
        work = work or _work(out.size)
        fx = np.add(eta * (-s * sampler.idx), (xc - sampler.x0 + c * xi) * sampler.idx,
                    out=work.fx[:out.size].reshape(out.shape))
        fy = np.add(eta * (c * sampler.idy), (yc - sampler.y0 + s * xi) * sampler.idy,
                    out=work.fy[:out.size].reshape(out.shape))
        sampler.at_inside(fx, fy, out, work)
    else:
        out[...] = sampler(xc + c * xi - s * eta, yc + s * xi + c * eta)


def _lattice_products(hm, sampler, spec, yaw, a, b, sub, grid, kernels):
    """Raw windows of lattice candidates times `kernels`: (len(a), kernels.shape[1]).

    The map is resampled once at g along yaw: the grid point (kx, ky) is at centre +
    R(yaw) (kx, ky) g, and candidate (a, b) takes the points (a m + i q - ox, b m + j q - oy),
    a strided sub-array. Windows are copied out `_window_chunk` at a time and multiplied
    while they are in the cache.
    """
    _, view, rows, cols = _lattice_view(hm, sampler, spec, yaw, a, b, sub, grid)
    return _window_products(view, rows, cols, kernels, grid.size)


#: float32 screening (`fast_best_matches`): a bound on |D32 - D| for the (steps x candidates)
#: distances of the float32 pass, relative to the scale (|s| + max |p|)^2 + n (max |z - z0|)^2
#: of a row (z0: the map's mid height). Measured errors are below 5e-7 of that scale on the
#: project's and the real boards (tests/test_transfer_screen.py checks 1/20 of the bound);
#: the bound is 1e-5 of it, and each block also compares D32 with D on every candidate
#: it recomputes (within a quarter of the bound, or the block is redone in float64).
SCREEN_REL = 1e-5
#: |C 1| times the map's half range (m) below which the float32 screen leaves out the
#: window-mean kernel (`TerrainScreen`): its effect on a distance is then ~1e-12 m^2 at most.
MEAN_KERNEL_NEGLIGIBLE = 1e-12
#: A block whose float32 shortlist holds more than this fraction of its candidates (flat
#: ground, where whole regions tie) is done in float64 like `fast_candidates`.
SCREEN_MAX_FRACTION = 0.25


@one_blas_thread()
def fast_best_matches(feats: Sequence[StepFeature], hm: HeightMap, basis: PCABasis,
                      spec: CandidateSpec = CandidateSpec(), progress: Callable[[int], None] | None = None,
                      workers: int | None = None, stats: dict | None = None):
    """`best_matches(feats, fast_candidates(hm, basis, spec))`, the same result, faster.

    Per yaw, the map less its mid height is resampled onto the rotated grid as in
    `fast_candidates` and kept in float32; the windows' projections and the (steps x
    candidates) distances are computed in float32 (half the memory traffic and twice the
    products' speed). With e a bound on |D32 - D| per step
    (SCREEN_REL), every candidate whose float64 distance is within the tie tolerance of its
    block's minimum has D32 <= min D32 + 2 e + tolerance: that shortlist (a few per step
    and block on rough ground) holds the block's best per step as `_block_best` finds it,
    and each block gives bounds min D32 -+ e on that best. Only where a block's lower bound
    comes within the tie tolerance of the best upper bound of all blocks (usually one or two
    blocks per step) is its best found exactly: its shortlist recomputed in float64 at the
    same grid points as `fast_candidates`, with `_block_best`'s rule. The others cannot
    change `best_matches`' merge (see `_resolve`), which is then applied as is. Blocks whose
    shortlist is large (flat ground) or whose recomputed distances disagree with the
    float32 ones by more than e / 4 are done wholly in float64.

    The float32 projections do not depend on the library: they are kept per terrain
    (`_terrain_screen`), and a later call on the same terrain, basis and spec starts from
    them. `stats`, a dict, gets the counts of screened, fallback and cached blocks and of
    recomputed candidates.
    """
    grid = basis.grid
    check_map(hm, grid)
    sub = _commensurate(spec.xy_step, grid)
    if sub is None or len(feats) == 0:
        return best_matches(feats, fast_candidates(hm, basis, spec, workers), progress, workers)
    seen = _seen(feats)
    S_2T = np.ascontiguousarray(seen.S_2.T, dtype=np.float32)
    screen = _terrain_screen(hm, basis, spec, sub)
    st = {"blocks": 0, "screened": 0, "fallback": 0, "recomputed": 0, "candidates": 0, "cached": 0}

    def one(yaw):
        blk, made = screen.block(yaw)
        return (None, made) if blk is None else (_screen_block(seen, S_2T, screen, blk), made)

    blocks = []
    # A screened block is small (its shortlist): all yaws may be in flight at once.
    yaws = spec.yaws()
    for bi, (sb, made) in enumerate(_map_ahead(one, yaws, workers, ahead=len(yaws))):
        blocks.append(sb)
        st["cached"] += int(sb is not None and not made)
        if progress:
            progress(bi)
    rows = _resolve(seen, screen, blocks)
    for sb in blocks:
        if sb is not None:
            st["blocks"] += 1
            st["candidates"] += len(sb.blk.x)
            st["recomputed"] += sb.recomputed
            st["fallback" if sb.full else "screened"] += 1
    out = _merge(len(feats), rows)
    if stats is not None:
        stats.update(st)
    return out


@dataclass
class ScreenBlock:
    """The candidates of one yaw as the screen sees them: centres, their place on the rotated
    grid (window i starts at grid point (kx0 + cols[i], ky0 + rows[i])) and the float32
    projections P32 of their windows with |P32|^2."""

    yaw: float
    x: np.ndarray
    y: np.ndarray
    rows: np.ndarray
    cols: np.ndarray
    kx0: int
    ky0: int
    P32: np.ndarray
    p2: np.ndarray


class TerrainScreen:
    """What `fast_best_matches` keeps of one terrain, basis and candidate spec: the kernels,
    the map's mid height and half range, and per yaw its `ScreenBlock` once made.

    Public so that its float32 error can be tested against the float64 projections: `block`
    gives a yaw's float32 projections, `full` the same block in float64 as `fast_candidates`
    makes it. The spec's xy_step must be commensurate with the feature spacing."""

    def __init__(self, hm: HeightMap, basis: PCABasis, spec: CandidateSpec, sub=None):
        """sub: `_commensurate(spec.xy_step, basis.grid)`, found when not given."""
        sub = sub if sub is not None else _commensurate(spec.xy_step, basis.grid)
        if sub is None:
            raise PlannerError(f"xy_step {spec.xy_step} is not commensurate with the feature spacing "
                               f"{basis.grid.spacing}: no terrain screen")
        self.hm, self.spec, self.sub, self.grid = hm, spec, sub, basis.grid
        self.kernels, self.c_ones, self.c_mu = _projection_kernels(basis)
        self.z0 = 0.5 * (float(np.min(hm.z)) + float(np.max(hm.z)))
        self.zr = 0.5 * (float(np.max(hm.z)) - float(np.min(hm.z)))
        # The float32 products leave out the mean kernel when C 1 is zero but for rounding
        # (the shipped basis): the term (C 1) mean(w), at most |C 1| zr, is then below
        # MEAN_KERNEL_NEGLIGIBLE, far inside the screen's bound; and 32 kernels multiply
        # faster than 33 (OpenBLAS's edge kernels).
        with_mean = float(np.linalg.norm(self.c_ones)) * max(self.zr, 1e-3) > MEAN_KERNEL_NEGLIGIBLE
        self.k32 = np.ascontiguousarray(self.kernels if with_mean else self.kernels[:, :-1], dtype=np.float32)
        self.c_ones32, self.c_mu32 = self.c_ones.astype(np.float32), self.c_mu.astype(np.float32)
        self.sampler = Sampler(hm)
        # The screen's grid is of z - z0: z0 changes no projection (the window mean is
        # removed) and keeps the float32 heights within zr of zero.
        self.sampler32 = Sampler(hm, offset=self.z0)
        self.blocks: dict = {}

    def block(self, yaw):
        """(the `ScreenBlock` of `yaw` or None when it has no candidate, whether it was
        made by this call)."""
        key = float(yaw)
        if key in self.blocks:
            return self.blocks[key], False
        grid, hm = self.grid, self.hm
        a, b, x, y = lattice(hm, self.spec, yaw, grid)
        if len(a) == 0:
            self.blocks[key] = None
            return None, True
        _, view32, rows, cols = _lattice_view(hm, self.sampler32, self.spec, yaw, a, b, self.sub, grid, np.float32)
        P32 = _window_products(view32, rows, cols, self.k32, grid.size)
        if P32.shape[1] > len(self.c_mu32):
            P32 = P32[:, :-1] - P32[:, -1:] * self.c_ones32
        P32 -= self.c_mu32
        sub = self.sub
        kx0, ky0 = int(a.min()) * sub.m - sub.ox, int(b.min()) * sub.m - sub.oy
        blk = ScreenBlock(key, x, y, rows, cols, kx0, ky0, P32, np.einsum("ij,ij->i", P32, P32))
        self.blocks[key] = blk
        return blk, True

    def products(self, blk: ScreenBlock, u: np.ndarray) -> np.ndarray:
        """Float64 raw windows of candidates u times the kernels, as `fast_candidates` has them:
        sampled at the same grid points, with the same arithmetic."""
        grid, n = self.grid, self.grid.size
        q = self.sub[0]
        out = np.empty((len(u), self.kernels.shape[1]))
        ii, jj = q * np.arange(grid.nx), q * np.arange(grid.ny)[:, None]
        ch = _window_chunk(n, np.float64)
        work = _work(min(ch, len(u)) * n)
        for k in range(0, len(u), ch):
            uc = u[k:k + ch]
            kx = (blk.kx0 + blk.cols[uc])[:, None, None] + ii
            ky = (blk.ky0 + blk.rows[uc])[:, None, None] + jj
            w = np.empty((len(uc), grid.ny, grid.nx))
            _grid_heights(self.hm, self.sampler, blk.yaw, grid.spacing / q, kx, ky, w, work,
                          (self.sub.hx, self.sub.hy))
            rows_product(w.reshape(-1, n), self.kernels, out[k:k + len(uc)])
        return out

    def full(self, blk: ScreenBlock) -> CandidateBlock:
        """The block in float64 as `fast_candidates` makes it (all its candidates)."""
        a, b, _, _ = lattice(self.hm, self.spec, blk.yaw, self.grid)
        view = _lattice_view(self.hm, self.sampler, self.spec, blk.yaw, a, b, self.sub, self.grid)[1]
        out = _window_products(view, blk.rows, blk.cols, self.kernels, self.grid.size)
        mean = out[:, -1]
        proj = out[:, :-1] - mean[:, None] * self.c_ones - self.c_mu
        return CandidateBlock(blk.yaw, blk.rows, blk.cols, blk.x, blk.y, mean, proj)


#: The kept screens, most recent last: (key, screen), the key as `_terrain_screen` makes it.
#: A screen holds about 30 MB for a four-board course (its projections and the map less z0).
_SCREENS: list = []
SCREENS_KEEP = 2
_SCREENS_LOCK = threading.Lock()


def _terrain_screen(hm: HeightMap, basis: PCABasis, spec: CandidateSpec, sub) -> TerrainScreen:
    """The kept screen of this terrain object, basis and spec, or a new (empty) one.

    The terrain is known by identity and, against a map changed in place, by its shape,
    extent and the sum of its heights; the basis by a hash of its arrays."""
    z = hm.z
    key = (z.shape, float(np.add.reduce(z, axis=None)), hm.extent,
           hashlib.sha1(np.ascontiguousarray(basis.components).tobytes()
                        + np.ascontiguousarray(basis.mean).tobytes()).hexdigest(), basis.grid, spec)
    with _SCREENS_LOCK:
        for i, (k, scr) in enumerate(_SCREENS):
            if scr.hm is hm and k == key:
                _SCREENS.append(_SCREENS.pop(i))
                return scr
        scr = TerrainScreen(hm, basis, spec, sub)
        _SCREENS.append((key, scr))
        del _SCREENS[:-SCREENS_KEEP]
        return scr


def clear_screen_cache() -> None:
    """Forget the kept screens (`fast_best_matches`): the next call on any terrain starts cold."""
    with _SCREENS_LOCK:
        _SCREENS.clear()


def kept_screens() -> int:
    """How many terrain screens are kept (at most SCREENS_KEEP)."""
    with _SCREENS_LOCK:
        return len(_SCREENS)


def _lattice_view(hm, sampler, spec, yaw, a, b, sub, grid, dtype=np.float64):
    """The grid of the candidates at `yaw` and its window view: (Z, view, rows, cols),
    candidate i's raw window being view[rows[i], cols[i]] (ny, nx), a strided sub-array of Z."""
    q, m, ox, oy = sub.q, sub.m, sub.ox, sub.oy
    g = grid.spacing / q
    a0, b0 = int(a.min()), int(b.min())
    # The last window of a row ends (nx - 1) q after it starts, at a m - ox + (nx - 1) q.
    Z = _rotated_grid(hm, sampler, yaw, g, a0 * m - ox, int(a.max()) * m - ox + (grid.nx - 1) * q,
                      b0 * m - oy, int(b.max()) * m - oy + (grid.ny - 1) * q, dtype, (sub.hx, sub.hy))
    return Z, _window_view(Z, q, grid), (b - b0) * m, (a - a0) * m


def _window_view(Z, q, grid):
    return sliding_window_view(Z, ((grid.ny - 1) * q + 1, (grid.nx - 1) * q + 1))[:, :, ::q, ::q]


def _window_chunk(size: int, dtype) -> int:
    """Windows per product: WINDOW_BYTES of them, a multiple of ROW_PAD."""
    return max(1, WINDOW_BYTES // (size * np.dtype(dtype).itemsize) // ROW_PAD) * ROW_PAD


def _window_products(view, rows, cols, kernels, size):
    """Raw windows view[rows[i], cols[i]] times `kernels`, `_window_chunk` windows at a time."""
    out = np.empty((len(rows), kernels.shape[1]), dtype=kernels.dtype)
    ch = _window_chunk(size, kernels.dtype)
    for k in range(0, len(rows), ch):
        sl = slice(k, k + ch)
        rows_product(view[rows[sl], cols[sl]].reshape(-1, size), kernels, out[sl])
    return out


#: OpenBLAS multiplies the lone last row of a product with an odd number of rows in
#: another kernel, which rounds differently; padded to a multiple of this, every row of
#: A @ B comes out the same whatever the other rows (checked in tests/test_transfer_blas.py).
#: That is what lets the screen recompute a few candidates and get `fast_candidates`' bits.
ROW_PAD = 16


def rows_product(A: np.ndarray, B: np.ndarray, out: np.ndarray) -> None:
    """out = A @ B, each row of it independent of the other rows of A (see ROW_PAD): the
    screen's float64 recompute of a few windows relies on it, so it is public to be tested."""
    m = len(A)
    if m % ROW_PAD == 0:
        np.matmul(A, B, out=out)
        return
    padded = np.zeros((m + ROW_PAD - m % ROW_PAD, A.shape[1]), dtype=A.dtype)
    padded[:m] = A
    out[...] = (padded @ B)[:m]


@dataclass
class _Screened:
    """One block after the float32 pass: per step, bounds lb <= dk <= ub on its best score
    and the shortlist holding that best; then, where needed, the best itself."""

    blk: ScreenBlock
    u: np.ndarray               # shortlisted candidates
    M: np.ndarray               # (len(u), steps): candidate shortlisted for the step
    D32: np.ndarray             # (len(u), steps) float32 |p|^2 - 2 s.p
    e: np.ndarray               # (steps,) bound on |D32 - D|
    lb: np.ndarray
    ub: np.ndarray
    c: np.ndarray               # per step once known: best candidate, dk, tie metric, mean
    dk: np.ndarray
    tk: np.ndarray
    mean: np.ndarray
    known: np.ndarray           # (steps,) bool
    full: bool = False          # done wholly in float64
    recomputed: int = 0         # candidates recomputed in float64


def _screen_block(seen, S_2T, screen: TerrainScreen, blk: ScreenBlock) -> _Screened:
    """The float32 pass over one block (S_2T: -2 S.T in float32): distances, bounds and
    shortlist; the block wholly in float64 when the shortlist is large."""
    P32, p2, n, x = blk.P32, blk.p2, screen.grid.size, blk.x
    ns = len(seen.S2)
    # Distances transposed, (candidates x steps): row-ordered products, no transposed copy.
    DT = np.empty((len(P32), ns), np.float32)
    ch = max(8, BLAS_MNK // max(S_2T.size, 1))
    for k in range(0, len(P32), ch):
        np.matmul(P32[k:k + ch], S_2T, out=DT[k:k + ch])
    DT += p2[:, None]
    # The error bound per step, and the shortlist.
    scale = (np.sqrt(seen.S2) + np.sqrt(float(p2.max()) * (1 + 1e-3))) ** 2 + n * screen.zr ** 2
    e = SCREEN_REL * scale
    dmin32 = DT.min(axis=0).astype(float)
    tol = TIE_ABS + TIE_REL * np.maximum(dmin32 + e + seen.S2, 0.0)
    lim32 = (dmin32 + 2 * e + tol) * (1 + 1e-6) + 1e-30
    MT = DT <= lim32.astype(np.float32)[None, :]
    u = np.flatnonzero(MT.any(axis=1))
    none = np.zeros(ns, bool)
    sb = _Screened(blk, u, MT[u], DT[u], e, np.maximum(dmin32 + seen.S2 - e, 0.0),
                   np.maximum(dmin32 + seen.S2 + e, 0.0), np.zeros(ns, np.intp), np.full(ns, np.inf),
                   np.full(ns, np.inf), np.zeros(ns), none)
    if len(u) > SCREEN_MAX_FRACTION * len(x):
        _full_best(seen, screen, sb)
    return sb


def _full_best(seen, screen: TerrainScreen, sb: _Screened) -> None:
    """sb's best for every step in float64, as `fast_candidates` and `_block_best` have it."""
    full = screen.full(sb.blk)
    sb.c, sb.dk, sb.tk = _block_best(seen, full)
    sb.mean = full.mean[sb.c]
    sb.lb = sb.ub = sb.dk
    sb.known = np.ones(len(sb.dk), bool)
    sb.full, sb.recomputed = True, len(sb.blk.x)


def _exact_best(seen, screen: TerrainScreen, sb: _Screened, steps: np.ndarray) -> None:
    """sb's best for the `steps` (bool) from their shortlists recomputed in float64; the
    whole block in float64 when a recomputed distance is off its float32 one by more than
    e / 4 (the bound would not hold)."""
    sel = sb.M[:, steps].any(axis=1)
    u = sb.u[sel]
    out = screen.products(sb.blk, u)
    sb.recomputed += len(u)
    mean = out[:, -1]
    proj = out[:, :-1] - mean[:, None] * screen.c_ones - screen.c_mu
    # All steps (the products' rounding must not depend on which), then the rows wanted.
    D = chunked_products(seen.S_2, proj)
    D += np.einsum("ij,ij->i", proj, proj)[None, :]
    r = np.flatnonzero(steps)
    D, Mu = D[r], sb.M[sel][:, r].T
    err = np.abs(sb.D32[sel][:, r].T.astype(float) - D)
    if not np.all(err[Mu] <= (sb.e[r, None] / 4 * np.ones_like(D))[Mu]):
        _full_best(seen, screen, sb)
        return
    D[~Mu] = np.inf
    sub = _Seen(seen.S_2[r], seen.S2[r], seen.fx[r], seen.fy[r], seen.fyaw[r])
    c, dk, tk = _reduce_best(sub, D, sb.blk.x[u], sb.blk.y[u], sb.blk.yaw)
    sb.c[r], sb.dk[r], sb.tk[r], sb.mean[r] = u[c], dk, tk, mean[c]
    sb.known[r] = True


def _resolve(seen, screen: TerrainScreen, blocks: list) -> list:
    """The rows of `_merge` (per block: count, (x, y, yaw, dk, mean, tk) per step) that give
    `best_matches`' result, with exact bests only where they can matter.

    For a step, let K be the blocks whose best dk is made exact for it (`want`), m the
    largest of those dk and W = TIE_ABS + TIE_REL (m + 1), at least the merge's tie
    tolerance at any score up to m + 2 W. If every other block's lower bound is above
    m + 2 W, leaving those out (dk = tk = inf) changes nothing: in the merge a state from K
    is never replaced by one of them (not better, not tied: they are more than the
    tolerance above it), and the first of K replaces any state of theirs (better by more
    than the tolerance), as it replaces the empty start; from there on the merge of all
    blocks and the merge of K go through the same states. K starts with the blocks whose
    lower bound is within 2 W of the best upper bound (the block holding the best is one)
    and grows until that holds.
    """
    live = [sb for sb in blocks if sb is not None]
    if not live:
        return [(0, None) for _ in blocks]
    gub = np.min([sb.ub for sb in live], axis=0)
    want = np.array([sb.lb for sb in live]) <= gub + 2 * (TIE_ABS + TIE_REL * (gub + 1.0))
    while True:
        for b, sb in enumerate(live):
            todo = want[b] & ~sb.known
            if todo.any():
                _exact_best(seen, screen, sb, todo)
        # Bounds again: a block redone in float64 has exact ones now.
        L = np.array([sb.lb for sb in live])
        m = np.where(want, np.array([sb.dk for sb in live]), -np.inf).max(axis=0)
        more = ~want & (L <= m + 2 * (TIE_ABS + TIE_REL * (m + 1.0)))
        if not more.any():
            break
        want |= more
    rows, live_rows = [], iter(want)
    for sb in blocks:
        if sb is None:
            rows.append((0, None))
            continue
        keep, blk, c = next(live_rows), sb.blk, sb.c
        rows.append((len(blk.x), (blk.x[c], blk.y[c], blk.yaw, np.where(keep, sb.dk, np.inf), sb.mean,
                                  np.where(keep, sb.tk, np.inf))))
    return rows


CANDIDATE_METHODS: dict[str, Callable] = {"reference": reference_candidates, "fast": fast_candidates}


# ---------------------------------------------------------------- steps


@dataclass
class StepFeature:
    """A source step seen by the matcher: its local frame on the source terrain and PCA coordinates."""

    frame: LocalFrame
    mean: float             # mean source-window height
    proj: np.ndarray        # (k,)


def step_features(steps: Sequence[Step], source: HeightMap | None, basis: PCABasis,
                  stored: FeatureGrid | None = None):
    """Per step: a StepFeature, or a string saying why the step cannot be matched.

    A step's stored feature (library format version 2) is used when `stored`, the grid it
    was sampled on, is the basis's grid; otherwise the feature is sampled from `source`,
    the terrain the step was recorded on."""
    out: list = []
    sample = []                     # (index in out, frame): features to sample from `source`
    for k, st in enumerate(steps):
        try:
            fr = stance_frame(st.start_feet)
        except FrameError as e:
            out.append(f"no local frame: {e}")
            continue
        if st.feature is not None and stored == basis.grid and len(st.feature) == basis.grid.size:
            out.append(StepFeature(fr, float(st.feature_mean), basis.project(st.feature)))
            continue
        if source is None:
            out.append("no stored height feature for the basis's grid, and no source terrain given")
            continue
        out.append(None)
        sample.append((len(out) - 1, fr))
    if sample:
        # All windows in one sampling call and one product: per step they cost more in calls
        # than in arithmetic.
        x, y, yaw = (np.array([getattr(fr, a) for _, fr in sample]) for a in ("x", "y", "yaw"))
        inside = window_inside(source, x, y, yaw, basis.grid)
        w = raw_window(source, x[inside], y[inside], yaw[inside], basis.grid)
        m = w.mean(axis=1)
        proj = iter(chunked_project(basis, w - m[:, None]))
        means = iter(m)
        for (k, fr), ok in zip(sample, inside):
            out[k] = StepFeature(fr, float(next(means)), next(proj)) if ok else "its window leaves the source terrain"
    return out


# ---------------------------------------------------------------- matching


def _tie_metric(fx, fy, fyaw, bx, by, byaw):
    """Preference among equally good candidates: nearest the step's own frame (yaw at 0.1 m/rad)."""
    return (bx - fx) ** 2 + (by - fy) ** 2 + (0.1 * (byaw - fyaw)) ** 2


def _sq_dist(S, P):
    """Squared distances (len(S), len(P)) between rows, from the difference (exact, no cancellation)."""
    d = S[:, None, :] - P[None, :, :]
    return np.einsum("ijk,ijk->ij", d, d)


def _sq_dist_fast(S, S2, P):
    """|s|^2 + |p|^2 - 2 s.p for all pairs, in place in one (len(S), len(P)) array."""
    D = S @ P.T
    D *= -2.0
    D += S2[:, None]
    D += np.einsum("ij,ij->i", P, P)[None, :]
    return np.maximum(D, 0.0, out=D)


@one_blas_thread()
def best_matches(feats: Sequence[StepFeature], blocks: Iterator[CandidateBlock],
                 progress: Callable[[int], None] | None = None, workers: int | None = None):
    """Per step, the best candidate over all blocks (ties: nearest the step's own frame).

    Returns (best, count): best is (nsteps, 5), rows x, y, yaw, score, mean; count is the
    number of candidates. Distances are |s|^2 + |p|^2 - 2 s.p (one matrix product per
    yaw); its rounding error (~1e-16 of |s|^2) is far below the tie tolerance.

    Each block's own best per step (`_block_best`, most of the work) is found on `workers`
    threads while the next blocks are made; the blocks are merged in yaw order, so the
    result does not depend on the number of threads.
    """
    seen = _seen(feats)

    def one(blk):
        row = _block_best(seen, blk)
        if row is None:
            return len(blk), None
        c, dk, tk = row
        return len(blk), (blk.x[c], blk.y[c], blk.yaw, dk, blk.mean[c], tk)

    return _merge(len(feats), _map_ahead(one, blocks, workers), progress)


def _seen(feats) -> "_Seen":
    S = np.array([f.proj for f in feats]).reshape(len(feats), -1)
    return _Seen(-2.0 * S, np.einsum("ij,ij->i", S, S), np.array([f.frame.x for f in feats]),
                 np.array([f.frame.y for f in feats]), np.array([f.frame.yaw for f in feats]))


def _merge(nsteps: int, rows, progress=None):
    """`best_matches`'s merge of the blocks' own bests, in yaw order: rows are (count, None)
    or (count, (x, y, yaw, dk, mean, tk)), each field per step but the yaw."""
    best = np.full((nsteps, 5), np.nan)
    best[:, 3] = np.inf
    tie = np.full(nsteps, np.inf)
    count = 0
    for bi, (n, row) in enumerate(rows):
        count += n
        if row is not None:
            x, y, yaw, dk, mean, tk = row
            cur = best[:, 3]
            tol = TIE_ABS + TIE_REL * np.where(np.isfinite(cur), cur, 0.0)
            better = dk < cur - tol
            tied = ~better & (dk <= cur + tol) & (tk < tie)
            up = better | tied
            best[up] = np.column_stack([x[up], y[up], np.full(int(up.sum()), yaw), dk[up], mean[up]])
            tie[up] = tk[up]
        if progress:
            progress(bi)
    return best, count


@dataclass(frozen=True)
class _Seen:
    """What `_block_best` needs of the steps: -2 S, |s|^2 and the steps' own frames."""

    S_2: np.ndarray
    S2: np.ndarray
    fx: np.ndarray
    fy: np.ndarray
    fyaw: np.ndarray


def _block_best(seen: _Seen, blk: CandidateBlock):
    """Per step, its best candidate in one block: (index c, score, tie metric), or None if empty."""
    if len(blk) == 0 or len(seen.S2) == 0:
        return None
    # |p|^2 - 2 s.p: |s|^2 is the same along a row, so it is added to the minima only
    # (two passes over the large array fewer).
    D = chunked_products(seen.S_2, blk.proj)
    D += np.einsum("ij,ij->i", blk.proj, blk.proj)[None, :]
    return _reduce_best(seen, D, blk.x, blk.y, blk.yaw)


def _reduce_best(seen: _Seen, D, x, y, yaw):
    """`_block_best`'s rule on D = |p|^2 - 2 s.p (steps x candidates at x, y, yaw; +inf for
    candidates left out): (index c, score, tie metric) per step."""
    # Candidates tied with each row's minimum; the one nearest the step's frame wins.
    # Rows with a single minimum (rough ground) need no more than the argmin.
    j = D.argmin(axis=1)
    dmin = D[np.arange(len(j)), j]
    dk = np.maximum(dmin + seen.S2, 0.0)
    lim = dmin + TIE_ABS + TIE_REL * dk
    tied_rows = np.flatnonzero(np.count_nonzero(D <= lim[:, None], axis=1) > 1)
    c = j.copy()
    for r in tied_rows:
        cand = np.flatnonzero(D[r] <= lim[r])
        t = _tie_metric(seen.fx[r], seen.fy[r], seen.fyaw[r], x[cand], y[cand], yaw)
        c[r] = cand[int(np.argmin(t))]
    tk = _tie_metric(seen.fx, seen.fy, seen.fyaw, x[c], y[c], yaw)
    return c, dk, tk


@one_blas_thread()
def multi_matches(feats: Sequence[StepFeature], blocks: Iterator[CandidateBlock], threshold: float,
                  max_matches: int, min_separation: float,
                  progress: Callable[[int], None] | None = None):
    """Per step, up to `max_matches` separated local minima below `threshold` (the Discussion).

    Greedy: the best remaining candidate is taken, then every candidate (at any yaw)
    within `min_separation` metres of it in XY is removed, until none is left below the
    threshold. The first match is the best match. Returns (list of lists of Match, count).
    """
    blks = []
    for bi, blk in enumerate(blocks):
        blks.append(blk)
        if progress:
            progress(bi)
    X = np.concatenate([b.x for b in blks]) if blks else np.zeros(0)
    Y = np.concatenate([b.y for b in blks]) if blks else np.zeros(0)
    YAW = np.concatenate([np.full(len(b), b.yaw) for b in blks]) if blks else np.zeros(0)
    MEAN = np.concatenate([b.mean for b in blks]) if blks else np.zeros(0)
    P = np.concatenate([b.proj for b in blks]) if blks else np.zeros((0, 1))
    out = []
    for f in feats:
        matches = []
        if len(X):
            d = _sq_dist_fast(f.proj[None, :], np.array([f.proj @ f.proj]), P)[0]
            alive = d <= threshold * (1 + 1e-6) + 1e-9
            while len(matches) < max_matches and alive.any():
                idx = np.flatnonzero(alive)
                dd = _sq_dist(f.proj[None, :], P[idx])[0]
                ok = dd <= threshold
                if not ok.any():
                    break
                idx, dd = idx[ok], dd[ok]
                dm = dd.min()
                keep = dd <= dm + TIE_ABS + TIE_REL * dm
                t = _tie_metric(f.frame.x, f.frame.y, f.frame.yaw, X[idx[keep]], Y[idx[keep]], YAW[idx[keep]])
                j = idx[keep][int(np.argmin(t))]
                matches.append(Match(float(X[j]), float(Y[j]), float(YAW[j]), float(dd[keep][np.argmin(t)]),
                                     float(MEAN[j])))
                alive &= (X - X[j]) ** 2 + (Y - Y[j]) ** 2 >= min_separation ** 2
        out.append(matches)
    return out, len(X)


#: Refinement: compass rounds from the lattice pose (coarse, they can leave a shallow basin),
#: then Levenberg-Marquardt iterations on the PCA residual (docs/transfer.md, Refinement).
REFINE_COMPASS, REFINE_LM = 2, 6


@one_blas_thread()
def refine(matches: list[tuple[int, Match]], feats, hm: HeightMap, basis: PCABasis,
           spec: CandidateSpec, iterations: int = REFINE_COMPASS, polish: int = REFINE_LM,
           workers: int | None = None) -> list[Match]:
    """Improve matches below the candidate lattice: a batched compass search in (x, y, yaw),
    then a damped Gauss-Newton (Levenberg-Marquardt) descent of the same score.

    The compass starts at half the lattice steps and halves a step size when no move
    improves the score (`iterations` rounds); Levenberg-Marquardt then takes `polish` steps
    from the window's derivatives, each at most half a lattice step. Moves keep the window on
    the map and the yaw within the limit, and a step is taken only if it lowers the score.
    Matches move together, so the cost is one sampling call per round; they are split among
    `workers` threads (default: the cores, at most 4). Each match's search is on its own
    row, so the split changes no result.
    """
    if not matches:
        return []
    P = np.array([[m.x, m.y, m.yaw] for _, m in matches])
    score = np.array([m.score for _, m in matches])
    S = np.array([feats[i].proj for i, _ in matches])
    sampler = Sampler(hm)
    workers = min(4, os.cpu_count() or 1) if workers is None else max(1, int(workers))
    parts = np.array_split(np.arange(len(P)), min(workers, max(1, len(P) // 16)))

    def one(ix):
        p, sc = _compass(P[ix], score[ix], S[ix], sampler, basis, spec, iterations)
        if polish:
            p, sc = _levenberg_marquardt(p, sc, S[ix], sampler, basis, spec, polish)
        return p, sc, _frame_windows(sampler, p[:, 0], p[:, 1], p[:, 2], basis.grid).mean(axis=-1)

    out = []
    for p, sc, means in _map_ahead(one, parts, workers):
        out += [Match(float(p[i, 0]), float(p[i, 1]), float(p[i, 2]), float(sc[i]), float(means[i]))
                for i in range(len(p))]
    return out


def _projection_kernels(basis: PCABasis):
    """(kernels, C 1, C mu): raw windows times the kernels give C w and mean(w), and
    C (w - mean(w)) - C mu = C w - (C 1) mean(w) - C mu: one product, no centred copy."""
    size = basis.grid.size
    kernels = np.ascontiguousarray(np.vstack([basis.components, np.full(size, 1.0 / size)]).T)
    return kernels, basis.components.sum(axis=1), basis.components @ basis.mean


def _allowed(hm, P, grid, spec) -> np.ndarray:
    """Poses (..., 3) whose window is on the map with the yaw within the limit."""
    return window_inside(hm, P[..., 0], P[..., 1], P[..., 2], grid) & (np.abs(P[..., 2]) <= spec.yaw_limit + 1e-12)


def _compass(P, score, S, sampler, basis: PCABasis, spec: CandidateSpec, iterations: int):
    """`refine`'s compass search for matches at P (n, 3) with scores and PCA coordinates S:
    (poses, scores) after `iterations` rounds."""
    grid, hm, n = basis.grid, sampler.hm, len(P)
    P, score = P.copy(), score.copy()
    h = np.tile([spec.xy_step / 2, spec.xy_step / 2, spec.yaw_step / 2], (n, 1))
    moves = np.vstack([np.eye(3), -np.eye(3)])                          # (6, 3)
    kernels, c_ones, c_mu = _projection_kernels(basis)
    out = np.empty((n * len(moves), kernels.shape[1]))
    for _ in range(iterations):
        T = P[:, None, :] + moves[None, :, :] * h[:, None, :]            # (n, 6, 3)
        ok = _allowed(hm, T, grid, spec)
        w = _frame_windows(sampler, T[..., 0], T[..., 1], T[..., 2], grid)    # (n, 6, size)
        rows_product(w.reshape(-1, grid.size), kernels, out)
        proj = (out[:, :-1] - out[:, -1:] * c_ones - c_mu).reshape(n, len(moves), -1)
        d = np.einsum("ijk,ijk->ij", proj - S[:, None, :], proj - S[:, None, :])
        d[~ok] = np.inf
        j = np.argmin(d, axis=1)
        dj = d[np.arange(n), j]
        improve = dj < score
        P[improve] = T[np.arange(n), j][improve]
        score[improve] = dj[improve]
        h[~improve] /= 2
    return P, score


#: Levenberg-Marquardt's damping: its start and its factors after a step taken or refused.
LM_DAMPING, LM_DOWN, LM_UP = 1e-3, 3.0, 4.0


def _levenberg_marquardt(P, score, S, sampler, basis: PCABasis, spec: CandidateSpec, iterations: int):
    """`refine`'s polish: the score is |r|^2 with r = C (w - mean(w)) - C mu - s, whose
    Jacobian in (x, y, yaw) is the projection of the window's derivatives (the bilinear
    interpolant's slopes); each step solves (J J^T + lambda diag(J J^T)) delta = -J r,
    clipped to half a lattice step, and is taken where it lowers the score."""
    grid, hm, n = basis.grid, sampler.hm, len(P)
    kernels, c_ones, c_mu = _projection_kernels(basis)
    k = len(c_mu)
    limit = np.array([spec.xy_step / 2, spec.xy_step / 2, spec.yaw_step / 2])

    def residual(Q):
        w, dw = _frame_windows_grad(sampler, Q[:, 0], Q[:, 1], Q[:, 2], grid)
        out = np.empty((len(Q) * 4, kernels.shape[1]))
        rows_product(np.concatenate([w[:, None, :], dw], axis=1).reshape(-1, grid.size), kernels, out)
        out = out.reshape(len(Q), 4, -1)
        r = out[:, 0, :k] - out[:, 0, k:] * c_ones - c_mu - S
        J = out[:, 1:, :k] - out[:, 1:, k:] * c_ones                     # (n, 3, k)
        d = np.einsum("ij,ij->i", r, r)
        d[~_allowed(hm, Q, grid, spec)] = np.inf
        return d, r, J

    P, score = P.copy(), score.copy()
    d, r, J = residual(P)
    score = np.minimum(score, d)            # the compass's own score, recomputed the same way
    lam = np.full(n, LM_DAMPING)
    eye = np.eye(3)
    for _ in range(iterations):
        A = np.einsum("nik,njk->nij", J, J)
        g = np.einsum("nik,nk->ni", J, r)
        damped = A + lam[:, None, None] * np.einsum("nii->ni", A)[:, :, None] * eye + 1e-18 * eye
        delta = np.clip(-np.linalg.solve(damped, g[..., None])[..., 0], -limit, limit)
        Q = P + delta
        d2, r2, J2 = residual(Q)
        better = d2 < score
        P[better], score[better], r[better], J[better] = Q[better], d2[better], r2[better], J2[better]
        lam[better] /= LM_DOWN
        lam[~better] *= LM_UP
    return P, score


# ---------------------------------------------------------------- transfer


class Progress:
    """A one-line progress bar on stderr (shown on a TTY or when forced)."""

    def __init__(self, total: int, label: str = "transfer", enabled: bool | None = None, stream=None):
        self.total, self.label = max(int(total), 1), label
        self.stream = stream or sys.stderr
        self.enabled = self.stream.isatty() if enabled is None else enabled
        self.t0 = time.perf_counter()

    def __call__(self, i: int):
        if not self.enabled:
            return
        done = min(i + 1, self.total)
        width = 30
        fill = int(width * done / self.total)
        el = time.perf_counter() - self.t0
        self.stream.write(f"\r{self.label} [{'#' * fill}{'.' * (width - fill)}] {done}/{self.total} {el:5.1f} s")
        if done == self.total:
            self.stream.write("\n")
        self.stream.flush()


def transfer_pose(feat: StepFeature, match: Match) -> Pose:
    """The rigid motion taking the step's local frame onto the matched frame.

    The matched frame's z keeps the step's height above the mean of its window: the
    feature is zero-mean, so the match says nothing about z beyond that.
    """
    src = feat.frame
    z = match.mean + (src.z - feat.mean)
    # Both frames turn about z only: T = (match frame) o (step frame)^-1 is the turn by the
    # yaw difference and a shift, written out (the Pose algebra costs more per step than
    # moving the step itself).
    d = match.yaw - src.yaw
    c, s = math.cos(d), math.sin(d)
    pos = np.array([match.x - (c * src.x - s * src.y), match.y - (s * src.x + c * src.y), z - src.z])
    return Pose(pos, np.array([math.cos(0.5 * d), 0.0, 0.0, math.sin(0.5 * d)]))


@dataclass
class TransferResult:
    library: Library
    report: dict
    matches: list = field(default_factory=list)   # per source step: list of Match (empty: unmatched)


def transfer_library(library: Library, source: HeightMap | None, terrain: HeightMap, basis: PCABasis | None = None,
                     threshold: float | None = None, spec: CandidateSpec = CandidateSpec(),
                     method: str = "fast", max_matches: int = 1, min_separation: float = 0.10,
                     refine_matches: bool = True, progress: bool | None = False,
                     name: str | None = None) -> tuple[Library, dict]:
    """Transfer `library` (recorded on `source`) to `terrain`; returns (new Library, report).

    `source` may be None when the steps carry their stored height features (format 2).

    `max_matches` > 1 places a step at up to that many separated local minima below the
    threshold, `min_separation` metres apart. Unmatched steps are left out of the new
    library and listed in the report with the reason and their best score.
    """
    res = transfer(library, source, terrain, basis, threshold, spec, method, max_matches, min_separation,
                   refine_matches, progress, name)
    return res.library, res.report


@one_blas_thread()
def transfer(library: Library, source: HeightMap | None, terrain: HeightMap, basis: PCABasis | None = None,
             threshold: float | None = None, spec: CandidateSpec = CandidateSpec(),
             method: str = "fast", max_matches: int = 1, min_separation: float = 0.10,
             refine_matches: bool = True, progress: bool | None = False,
             name: str | None = None) -> TransferResult:
    """`transfer_library` with the matches themselves (TransferResult).

    Phases: check the inputs, see the source steps (`step_features`), match them on the
    candidate lattice, refine, apply the threshold, place the matched steps and report.
    """
    _check_inputs(library, source, terrain, method, max_matches)
    basis = basis if basis is not None else PCABasis.load()
    basis.check_grid(basis.grid)
    check_map(terrain, basis.grid)
    if threshold is None:
        threshold = DEFAULT_THRESHOLD if refine_matches else DEFAULT_THRESHOLD_LATTICE
    t0 = time.perf_counter()
    name = name if name is not None else (library.name or library.source or "library")

    feats = step_features(library.steps, source, basis, stored_grid(library))
    bar = Progress(len(spec.yaws()), f"transfer {len(library)} steps", enabled=progress)
    blocks = CANDIDATE_METHODS[method](terrain, basis, spec)
    # Lattice candidates first (best, or separated minima below a looser bound, so that
    # refinement can bring them under the threshold); the threshold is applied last.
    lattice_bound = threshold * (LATTICE_SLACK if refine_matches else 1.0)
    per_step, count = _lattice_matches(feats, blocks, lattice_bound, max_matches, min_separation, bar,
                                       (terrain, basis, spec) if method == "fast" else None)
    t_match = time.perf_counter() - t0
    if refine_matches:
        # A lattice score above the lattice bound is not refined: true matches score at most
        # a third of it on the lattice (docs/transfer.md), so refinement would not bring it
        # under the threshold; it stays the step's best pose in the report.
        todo = [(i, k) for i, p in enumerate(per_step) for k, m in enumerate(p) if m.score <= lattice_bound]
        refined = refine([(i, per_step[i][k]) for i, k in todo], feats, terrain, basis, spec)
        for (i, k), m in zip(todo, refined):
            per_step[i][k] = m
    best_pose = {i: min(p, key=lambda m: m.score) for i, p in enumerate(per_step) if p}
    per_step = [sorted((m for m in p if m.score <= threshold), key=lambda m: m.score) for p in per_step]
    out_steps, report_steps = _place_steps(library, feats, per_step, best_pose, name, threshold, count,
                                           max_matches > 1)
    n_matched = sum(1 for p in per_step if p)
    wall = time.perf_counter() - t0
    report = {
        "library": name, "source_terrain": source.name if source is not None else "(stored features)",
        "terrain": terrain.name,
        "method": method, "threshold": threshold, "candidates": dict(spec.as_dict(), count=int(count)),
        "max_matches": max_matches, "min_separation": min_separation, "refined": bool(refine_matches),
        "basis": {k: basis.provenance.get(k) for k in ("path", "n_components", "explained_fraction", "created")},
        "nsteps": len(library), "matched": n_matched, "placed": len(out_steps),
        "time_match_s": t_match, "time_total_s": wall, "steps": report_steps,
    }
    log.info("transfer %s -> %s: %d of %d steps matched (%d placements), %d candidates, %.2f s",
             name, terrain.name, n_matched, len(library), len(out_steps), count, wall)
    meta = {"transfer": {k: v for k, v in report.items() if k != "steps"}}
    lib = Library(out_steps, name=f"{name}@{terrain.name}", terrain=str(terrain.meta.get("spec", terrain.name)),
                  source=name, meta=meta)
    return TransferResult(lib, report, per_step)


def _check_inputs(library, source, terrain, method: str, max_matches: int) -> None:
    if not isinstance(library, Library):
        raise PlannerError(f"transfer: library must be a Library, got {type(library).__name__}")
    for label, hm in (("source terrain", source), ("terrain", terrain)):
        if hm is None and label == "source terrain":
            continue                    # the steps' stored features stand in for it
        if not isinstance(hm, HeightMap):
            raise PlannerError(f"transfer: {label} must be a HeightMap, got {type(hm).__name__}")
    if method not in CANDIDATE_METHODS:
        raise PlannerError(f"unknown matcher {method!r}; use one of {sorted(CANDIDATE_METHODS)}")
    if max_matches < 1:
        raise PlannerError(f"max_matches must be >= 1, got {max_matches}")


def _lattice_matches(feats, blocks, lattice_bound: float, max_matches: int, min_separation: float,
                     progress, screen=None) -> tuple[list[list[Match]], int]:
    """Per step (features or reasons), its lattice matches; and the number of candidates.

    screen: (terrain, basis, spec) of the fast matcher, whose best matches are then those of
    `fast_best_matches` (the same, faster) rather than of `blocks`."""
    good = [i for i, f in enumerate(feats) if isinstance(f, StepFeature)]
    gfeats = [feats[i] for i in good]
    per_step: list[list[Match]] = [[] for _ in feats]
    if not gfeats:                     # nothing to match: only count the candidates
        return per_step, sum(len(b) for b in blocks)
    if max_matches == 1:
        best, count = (fast_best_matches(gfeats, *screen, progress=progress) if screen is not None else
                       best_matches(gfeats, blocks, progress))
        for gi, i in enumerate(good):
            if np.isfinite(best[gi, 3]):
                per_step[i] = [Match(*best[gi])]
    else:
        mm, count = multi_matches(gfeats, blocks, lattice_bound, max_matches, min_separation, progress)
        for gi, i in enumerate(good):
            per_step[i] = mm[gi]
    return per_step, count


def _place_steps(library: Library, feats, per_step, best_pose: dict, name: str, threshold: float,
                 count: int, list_matches: bool):
    """The transferred steps (one per accepted match) and the report entry of every source step."""
    out_steps, report_steps = [], []
    for i, st in enumerate(library.steps):
        entry = {"step": i, "matched": bool(per_step[i])}
        f = feats[i]
        if isinstance(f, str):
            entry["reason"] = f
        else:
            entry["source_frame"] = {"x": f.frame.x, "y": f.frame.y, "yaw": f.frame.yaw}
            if i in best_pose:
                bm = best_pose[i]
                entry.update(x=bm.x, y=bm.y, yaw=bm.yaw, score=bm.score, rms=bm.rms)
            if not per_step[i]:
                entry["reason"] = ("no candidate window fits on the terrain" if count == 0 else
                                   "no candidate below the threshold" if i not in best_pose else
                                   f"best score {best_pose[i].score:.4g} above the threshold {threshold:.4g}")
        placed = []
        for m in per_step[i]:
            T = transfer_pose(f, m)
            new = st.transformed(T, origin="transferred", source_library=name, source_step=i,
                                 match_score=m.score)
            out_steps.append(new)
            placed.append({"x": m.x, "y": m.y, "z": float(T.apply(np.array([f.frame.x, f.frame.y, f.frame.z]))[2]),
                           "yaw": m.yaw, "score": m.score, "rms": m.rms, "index": len(out_steps) - 1})
        if placed:
            entry["z"] = placed[0]["z"]
            if list_matches:
                entry["matches"] = placed
        report_steps.append(entry)
    return out_steps, report_steps


__all__ = [
    "CandidateSpec", "CandidateBlock", "Match", "StepFeature", "TransferResult", "DEFAULT_THRESHOLD",
    "lattice", "count_candidates", "reference_candidates", "fast_candidates", "step_features",
    "best_matches", "fast_best_matches", "multi_matches", "refine", "transfer_pose", "transfer_library", "transfer",
    "Progress", "clear_screen_cache", "kept_screens", "SCREENS_KEEP", "one_blas_thread", "blas_thread_counts",
    "Sampler", "TerrainScreen", "ScreenBlock", "rows_product", "chunked_products", "chunked_project", "ROW_PAD",
    "SCREEN_REL",
]
