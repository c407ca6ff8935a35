"""Calibration: where the motion-capture frame sits in the world (terrain) frame.

As in the paper, markers on the terrain boards have known terrain positions; the mocap
system measures them. A rigid fit (Kabsch/Umeyama, no scale) of three or more such pairs
gives the transform T (source z-up frame -> world), written as the [calibration] table of a
mocap configuration file. With `yaw_only` the fit keeps the source's z axis along gravity
(mocap systems are levelled at calibration) and fits only yaw and translation.

Points file, TOML:

    frame = "zup"            # or "ned": the convention of the measured coordinates
    [[point]]
    name = "board1_corner_a"  # optional
    measured = [x, y, z]      # in the mocap frame, metres
    terrain = [x, y, z]       # known position in the world (terrain) frame

or CSV with a header: name,mx,my,mz,tx,ty,tz (name optional; '#' comments).
"""

from __future__ import annotations

import csv
import io
import math
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from common.atomic import write_text_atomic
from common.config import read_toml
from common.errors import ConfigError, TrajlibError
from common.frames import Pose, matrix_to_quat, ned_points_to_zup, quat_to_rpy, rot_z


class CalibrationError(TrajlibError):
    """Too few points, a degenerate set, or an unreadable points file."""



@dataclass
class Fit:
    transform: Pose          # source z-up frame -> world
    residuals: np.ndarray    # per point, metres
    names: list

    @property
    def rms(self) -> float:
        return float(np.sqrt(np.mean(self.residuals ** 2)))


def fit_rigid(measured, terrain, yaw_only: bool = False, names=None, min_spread: float = 1e-3) -> Fit:
    """Least-squares R, t with terrain ~= R @ measured + t (measured in the z-up frame)."""
    P = np.asarray(measured, float)
    Q = np.asarray(terrain, float)
    if P.ndim != 2 or P.shape[1] != 3 or P.shape != Q.shape:
        raise CalibrationError(f"need matching lists of 3-D points, got {P.shape} and {Q.shape}")
    n = len(P)
    if n < 3:
        raise CalibrationError(f"need at least 3 point pairs for a calibration, got {n}")
    if not (np.all(np.isfinite(P)) and np.all(np.isfinite(Q))):
        raise CalibrationError("points contain NaN or inf")
    pc, qc = P.mean(axis=0), Q.mean(axis=0)
    A, B = P - pc, Q - qc
    for X, what in ((A, "measured"), (B, "terrain")):
        sv = np.linalg.svd(X, compute_uv=False)
        if sv[1] < min_spread * math.sqrt(n):
            raise CalibrationError(
                f"the {what} points are (nearly) collinear or coincident (singular values "
                f"{', '.join(f'{v:.3g}' for v in sv)} m): use at least 3 points not on one line, "
                "spread over the terrain")
    if yaw_only:
        h = A[:, :2].T @ B[:, :2]
        yaw = math.atan2(h[0, 1] - h[1, 0], h[0, 0] + h[1, 1])
        R = rot_z(yaw)
    else:
        H = A.T @ B
        U, _, Vt = np.linalg.svd(H)
        d = np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0
        R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    t = qc - R @ pc
    res = np.linalg.norm(P @ R.T + t - Q, axis=1)
    return Fit(Pose(t, matrix_to_quat(R)), res, list(names or [f"p{i}" for i in range(n)]))


def load_points(path) -> tuple[np.ndarray, np.ndarray, list]:
    """(measured in the z-up frame, terrain, names) from a TOML or CSV points file."""
    path = Path(path)
    frame = "zup"
    rows = []
    if path.suffix.lower() == ".toml":
        raw = read_toml(path, "calibration points file")
        frame = raw.get("frame", "zup")
        for i, p in enumerate(raw.get("point", [])):
            try:
                rows.append((str(p.get("name", f"p{i}")), [float(v) for v in p["measured"]],
                             [float(v) for v in p["terrain"]]))
            except (AttributeError, KeyError, TypeError, ValueError):
                raise CalibrationError(f"{path}: point {i} needs measured = [x, y, z] and "
                                       "terrain = [x, y, z]") from None
    else:
        try:
            text = path.read_text()
        except (OSError, UnicodeDecodeError) as e:
            raise CalibrationError(f"{path}: cannot read points file: {e}") from None
        lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
        for i, r in enumerate(csv.DictReader(io.StringIO("\n".join(lines)), skipinitialspace=True)):
            try:
                rows.append((r.get("name") or f"p{i}", [float(r[k]) for k in ("mx", "my", "mz")],
                             [float(r[k]) for k in ("tx", "ty", "tz")]))
            except (KeyError, TypeError, ValueError):
                raise CalibrationError(f"{path}: CSV row {i + 1} needs columns mx,my,mz,tx,ty,tz "
                                       "(header line first)") from None
    if frame not in ("zup", "ned"):
        raise CalibrationError(f"{path}: frame must be 'zup' or 'ned', got {frame!r}")
    if any(len(m) != 3 or len(t) != 3 for _, m, t in rows):
        raise CalibrationError(f"{path}: every point needs 3 coordinates")
    names = [r[0] for r in rows]
    M = np.array([r[1] for r in rows], float).reshape(-1, 3)
    T = np.array([r[2] for r in rows], float).reshape(-1, 3)
    if frame == "ned":
        M = ned_points_to_zup(M)
    return M, T, names


def calibration_toml(fit: Fit, yaw_only: bool, source: str = "") -> str:
    q = fit.transform.quat
    r, p, y = quat_to_rpy(q)
    lines = [
        "[calibration]",
        "# The source's z-up frame in the world (terrain) frame, written by `trajlib mocap calibrate`"
        + (f" from {source}" if source else "") + ".",
        f"# {'yaw-only' if yaw_only else 'full rotation'} fit of {len(fit.residuals)} points; "
        f"rpy = ({r:.9f}, {p:.9f}, {y:.9f}) rad",
        f"pos = [{', '.join(repr(float(v)) for v in fit.transform.pos)}]",
        f"quat = [{', '.join(repr(float(v)) for v in q)}]   # (w, x, y, z)",
        f"rms_m = {fit.rms!r}",
        f"points = {len(fit.residuals)}",
    ]
    return "\n".join(lines) + "\n"


def write_calibration(path, fit: Fit, yaw_only: bool = False, source: str = "") -> None:
    """Replace (or add) the [calibration] table of `path`, keeping the rest of the file."""
    path = Path(path)
    block = calibration_toml(fit, yaw_only, source)
    old = path.read_text() if path.exists() else ""
    lines = old.splitlines(keepends=True)
    start = next((i for i, ln in enumerate(lines) if re.match(r"\s*\[calibration\]\s*(#.*)?$", ln)), None)
    if start is None:
        new = old + ("\n" if old and not old.endswith("\n\n") else "") + block
    else:
        end = next((i for i in range(start + 1, len(lines)) if re.match(r"\s*\[", lines[i])), len(lines))
        while end > start + 1 and lines[end - 1].strip().startswith("#"):
            end -= 1        # comments just above the next table belong to it
        new = "".join(lines[:start]) + block + ("\n" if end < len(lines) else "") + "".join(lines[end:])
    # Re-parse the text before it replaces the file; common.config.read_toml reads files only.
    try:
        tomllib.loads(new)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: would not be valid TOML after the update ({e}); not written") from None
    write_text_atomic(path, new)


def report(fit: Fit) -> str:
    r, p, y = quat_to_rpy(fit.transform.quat)
    out = [f"{'point':<20} {'residual_mm':>12}"]
    out += [f"{n:<20} {v * 1e3:12.3f}" for n, v in zip(fit.names, fit.residuals)]
    out += [f"{'RMS':<20} {fit.rms * 1e3:12.3f}",
            f"translation (m): {np.array2string(fit.transform.pos, precision=6)}",
            f"rotation rpy (rad): [{r:.6f} {p:.6f} {y:.6f}]"]
    return "\n".join(out)
