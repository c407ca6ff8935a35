"""Board files: read `.npz` (the project's own layout and the converted LittleDog boards) and
the original MATLAB `.mat` boards, and write `.npz` atomically (format in docs/terrain.md).

These functions move raw arrays, name and meta; `HeightMap.load` and `HeightMap.save` wrap
them and validate the grid.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from common.atomic import atomic_path
from common.errors import TerrainError

#: Version of the project's own .npz layout, stored in `meta["format"]`.
FORMAT_VERSION = 1


def read_board(path: Path):
    """(x, y, z, name, meta) from a `.npz` or `.mat` board file, unvalidated."""
    suffix = path.suffix.lower()
    if suffix == ".npz":
        return read_npz(path)
    if suffix == ".mat":
        return read_mat(path)
    raise TerrainError(f"terrain '{path}': unknown file type {path.suffix!r} (use .npz or .mat)")


def read_npz(path: Path):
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


def read_mat(path: Path):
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


def write_npz(path: Path, x, y, z, name: str, meta: dict, dtype=np.float64) -> Path:
    """Write a board as compressed `.npz` atomically; `meta` gains the format version."""
    if path.suffix.lower() != ".npz":
        raise TerrainError(f"terrain '{path}': can only save .npz files")
    meta = dict(meta)
    meta.setdefault("format", FORMAT_VERSION)
    try:
        meta_json = json.dumps(meta, sort_keys=True)
    except (TypeError, ValueError) as e:
        raise TerrainError(f"terrain '{name}': meta is not JSON-serialisable ({e})") from None
    with atomic_path(path) as tmp:
        # An open file, so numpy cannot append a suffix to the temporary name.
        with open(tmp, "wb") as f:
            np.savez_compressed(
                f,
                x=np.asarray(x).astype(dtype),
                y=np.asarray(y).astype(dtype),
                z=np.asarray(z).astype(dtype),
                name=np.array(name),
                meta=np.array(meta_json),
            )
    return path
