"""From a recorded demonstration to a self-contained step library (paper, section III).

`library_from_recording` segments an lcm-logger file (planner/segment.py), stores every
step's height feature on the terrain it was recorded on (format version 2, so that the
library transfers without that terrain at hand) and writes the library with its
provenance. The command line (`trajlib library segment`, `trajlib library demonstrate`)
and the shipped-library build call it; running the stack that makes the recording is the
tools' business (tools/library_tool.py), since the planner never starts processes.
"""

from __future__ import annotations

import datetime
import logging
from pathlib import Path

from common.library import Library
from common.terrain import HeightMap

from .features import PCABasis, attach_features
from .segment import MAX_GAP, SETTLE, SegmentReport, segment, segment_log

log = logging.getLogger(__name__)


def library_from_recording(log_path, terrain: HeightMap, terrain_spec: str, out=None, *,
                           name: str | None = None, basis: PCABasis | None = None,
                           provenance: dict | None = None, max_gap: float = MAX_GAP,
                           settle: float = SETTLE) -> tuple[Library, SegmentReport]:
    """Segment `log_path` into a Library on `terrain` (spec `terrain_spec`) and store the
    steps' features; write it to `out` when given. `provenance` (script, command, ...) goes
    into the metadata beside the recording's name and time span."""
    lib, report = segment_log(log_path, terrain=terrain_spec, name=name, max_gap=max_gap, settle=settle)
    return _finish(lib, report, terrain, terrain_spec, out, basis, provenance, Path(log_path).name)


def library_from_samples(samples, terrain: HeightMap, terrain_spec: str, out=None, *,
                         name: str = "", source: str = "", basis: PCABasis | None = None,
                         provenance: dict | None = None, max_gap: float = MAX_GAP,
                         settle: float = SETTLE) -> tuple[Library, SegmentReport]:
    """`library_from_recording` for the per-tick samples of an in-process run (the harness's
    `record=True`, the look-ahead demonstrator's kept run) instead of a log file."""
    lib, report = segment(samples, name=name, terrain=terrain_spec, source=source,
                          max_gap=max_gap, settle=settle)
    return _finish(lib, report, terrain, terrain_spec, out, basis, provenance, source or name)


def _finish(lib, report, terrain, terrain_spec, out, basis, provenance, what):
    n = attach_features(lib, terrain, basis)
    if n < len(lib):
        report.warnings.append(f"{len(lib) - n} steps have no height feature: their window leaves {terrain.name}")
    prov = {"created": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
            "terrain_spec": terrain_spec}
    prov.update(provenance or {})
    lib.meta["provenance"] = prov
    lib.meta["segmentation"]["warnings"] = list(report.warnings)
    if out is not None:
        lib.save(out)
        log.info("wrote %s: %d steps from %s", out, len(lib), what)
    return lib, report
