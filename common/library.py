"""The trajectory library of the paper: footsteps with their start state, action and origin.

A Step starts when all four feet are on the ground. Its start state is the four foot
positions (world frame), the body pose and the 12 joint angles; its action is the joint-angle
sequence at 100 Hz from lift-off until all four feet are down again, with the body pose and
the stance configuration (which feet are on the ground) at each sample. Its origin says
where it came from: recorded (teleoperation), synthetic (made from the robot model),
planned (footstep planner) or transferred (from step k of library L, with the match score).

File format (docs/formats.md, version 2; version 1 is still read): one .npz per library,
arrays of all steps concatenated with offsets, written atomically, with each step's height
feature when it was computed; `Library.to_lcm()` is the PLAN message (without features).
"""

from __future__ import annotations

import json
import zipfile
import zlib
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from .atomic import atomic_path
from .errors import LibraryError
from .frames import Pose, quat_normalize

FORMAT = "trajlib-library"
FORMAT_VERSION = 2
#: Versions this code reads: 1 lacks the stored height features (docs/formats.md).
READ_VERSIONS = (1, 2)
SAMPLE_RATE = 100.0
#: Valid values of Step.origin (docs/formats.md).
ORIGINS = ("recorded", "synthetic", "planned", "transferred")


@dataclass
class Step:
    start_feet: np.ndarray          # (4, 3) world
    start_body_pos: np.ndarray      # (3,)
    start_body_quat: np.ndarray     # (4,) w, x, y, z
    start_q: np.ndarray             # (12,)
    t: np.ndarray                   # (n,) seconds from lift-off
    q: np.ndarray                   # (n, 12)
    body_pos: np.ndarray            # (n, 3)
    body_quat: np.ndarray           # (n, 4)
    stance: np.ndarray              # (n, 4) bool
    origin: str = "recorded"
    source_library: str = ""
    source_step: int = -1
    match_score: float = 0.0
    # Steps without joint samples (planned): the footholds after the step (4, 3) and the
    # body's hypothetical placement during its swing (x, y, z, yaw). None for the others,
    # whose final feet come from the forward kinematics of their last sample.
    end_feet: np.ndarray | None = None
    planned_body: np.ndarray | None = None
    # The height feature of section V at the step's start (planner/features.py): the zero-mean
    # profile on the library's feature grid and the mean height it was taken from. Stored so
    # that transfer needs no source terrain; None when it was not computed.
    feature: np.ndarray | None = None
    feature_mean: float = float("nan")

    def __post_init__(self):
        self.start_feet = np.asarray(self.start_feet, float).reshape(4, 3)
        self.start_body_pos = np.asarray(self.start_body_pos, float).reshape(3)
        self.start_body_quat = np.asarray(self.start_body_quat, float).reshape(4)
        self.start_q = np.asarray(self.start_q, float).reshape(12)
        self.t = np.asarray(self.t, float).reshape(-1)
        n = len(self.t)
        self.q = np.asarray(self.q, float).reshape(n, 12)
        self.body_pos = np.asarray(self.body_pos, float).reshape(n, 3)
        self.body_quat = np.asarray(self.body_quat, float).reshape(n, 4)
        self.stance = np.asarray(self.stance, bool).reshape(n, 4)
        if self.origin not in ORIGINS:
            raise LibraryError(f"step origin {self.origin!r} is not one of {ORIGINS}")
        if self.end_feet is not None:
            self.end_feet = np.asarray(self.end_feet, float).reshape(4, 3)
            if not np.all(np.isfinite(self.end_feet)):
                raise LibraryError("step field end_feet has NaN or infinite values")
        if self.planned_body is not None:
            self.planned_body = np.asarray(self.planned_body, float).reshape(4)
            if not np.all(np.isfinite(self.planned_body)):
                raise LibraryError("step field planned_body has NaN or infinite values")
        if self.feature is not None:
            self.feature = np.asarray(self.feature, float).reshape(-1)
            self.feature_mean = float(self.feature_mean)
            if not (np.all(np.isfinite(self.feature)) and np.isfinite(self.feature_mean)):
                raise LibraryError("step field feature (or feature_mean) has NaN or infinite values")
        if self.n == 0 and self.end_feet is None and self.origin == "planned":
            raise LibraryError("a planned step without joint samples needs its footholds (end_feet)")
        for name in ("start_feet", "start_body_pos", "start_body_quat", "start_q", "t", "q",
                     "body_pos", "body_quat"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise LibraryError(f"step field {name} has NaN or infinite values")

    @property
    def n(self) -> int:
        return len(self.t)

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0]) if self.n else 0.0

    def swing_legs(self) -> list[int]:
        """Legs that leave the ground at some sample of the step."""
        return [i for i in range(4) if not self.stance[:, i].all()] if self.n else []

    def final_feet(self) -> np.ndarray:
        """Foot positions (world) at the end of the step, from the last sample's FK."""
        from .kinematics import feet_world
        if self.end_feet is not None:
            return self.end_feet.copy()
        if self.n == 0:
            return self.start_feet.copy()
        return feet_world(self.q[-1], Pose(self.body_pos[-1], quat_normalize(self.body_quat[-1])))

    def transformed(self, T: Pose, **changes) -> "Step":
        """The same step moved rigidly by T (world -> world); joint angles are unchanged.
        Its stored height feature is dropped: it described the terrain where it was."""
        changes.setdefault("feature", None)
        changes.setdefault("feature_mean", float("nan"))
        # T's rotation once for all the step's arrays, and T.quat * q written out per
        # component: the same arithmetic as Pose.apply and frames.quat_multiply, bit for bit,
        # without their per-call overheads (transfer moves hundreds of steps).
        Rt, pos = T.R.T, np.asarray(T.pos, float)
        def apply(p):
            return np.asarray(p, float) @ Rt + pos
        aw, ax, ay, az = np.asarray(T.quat, float)
        def q_apply(qs):
            qs = np.asarray(qs, float)
            bw, bx, by, bz = qs[..., 0], qs[..., 1], qs[..., 2], qs[..., 3]
            out = np.empty(np.broadcast_shapes(qs.shape, (4,)))
            out[..., 0] = aw * bw - ax * bx - ay * by - az * bz
            out[..., 1] = aw * bx + ax * bw + ay * bz - az * by
            out[..., 2] = aw * by - ax * bz + ay * bw + az * bx
            out[..., 3] = aw * bz + ax * by - ay * bx + az * bw
            return quat_normalize(out)
        return replace(
            self,
            start_feet=apply(self.start_feet),
            start_body_pos=apply(self.start_body_pos),
            start_body_quat=q_apply(self.start_body_quat),
            body_pos=apply(self.body_pos) if self.n else self.body_pos,
            body_quat=q_apply(self.body_quat) if self.n else self.body_quat,
            end_feet=None if self.end_feet is None else apply(self.end_feet),
            planned_body=None if self.planned_body is None else _moved_xyz_yaw(T, self.planned_body),
            **changes,
        )


def _moved_xyz_yaw(T: Pose, xyz_yaw) -> np.ndarray:
    """An (x, y, z, yaw) placement moved by the rigid motion T (its yaw turns with T's)."""
    from .frames import quat_to_rpy
    return np.r_[T.apply(np.asarray(xyz_yaw[:3], float)), float(xyz_yaw[3]) + float(quat_to_rpy(T.quat)[2])]


@dataclass
class Library:
    steps: list = field(default_factory=list)
    name: str = ""
    terrain: str = ""
    source: str = ""
    meta: dict = field(default_factory=dict)
    plan_id: int = 0                    # set by the planner for each plan it publishes
    goal: np.ndarray | None = None      # a plan's goal (x, y, z), world frame
    goal_tolerance: float = 0.0
    # How the steps' stored features were made: {"grid": {nx, ny, spacing}, "basis": {...}}
    # (planner.features.attach_features); None when no step carries one.
    feature_info: dict | None = None

    def __len__(self):
        return len(self.steps)

    def __iter__(self):
        return iter(self.steps)

    def __getitem__(self, i):
        return self.steps[i]

    def start_feet(self) -> np.ndarray:
        """(nsteps, 4, 3): the nearest-step policy's lookup table."""
        return np.array([s.start_feet for s in self.steps]).reshape(-1, 4, 3)

    # ------------------------------------------------------------ file format

    def save(self, path) -> Path:
        path = Path(path)
        if path.suffix != ".npz":
            raise LibraryError(f"{path}: a library file must end in .npz")
        steps = self.steps
        offsets = np.cumsum([0] + [s.n for s in steps]).astype(np.int64)

        def cat(name, width):
            arrs = [getattr(s, name).reshape(-1, *width) for s in steps]
            return np.concatenate(arrs) if arrs else np.zeros((0, *width))
        header = {"format": FORMAT, "version": FORMAT_VERSION, "name": self.name,
                  "terrain": self.terrain, "source": self.source, "meta": self.meta,
                  "nsteps": len(steps), "sample_rate": SAMPLE_RATE, "plan_id": int(self.plan_id),
                  "goal": None if self.goal is None else [float(v) for v in self.goal],
                  "goal_tolerance": float(self.goal_tolerance), "feature": self.feature_info}
        nan = np.full((4, 3), np.nan)
        arrays = dict(
            header=np.array(json.dumps(header)),
            offsets=offsets,
            start_feet=np.array([s.start_feet for s in steps]).reshape(-1, 4, 3),
            start_body_pos=np.array([s.start_body_pos for s in steps]).reshape(-1, 3),
            start_body_quat=np.array([s.start_body_quat for s in steps]).reshape(-1, 4),
            start_q=np.array([s.start_q for s in steps]).reshape(-1, 12),
            t=cat("t", ()), q=cat("q", (12,)), body_pos=cat("body_pos", (3,)),
            body_quat=cat("body_quat", (4,)), stance=cat("stance", (4,)).astype(bool),
            origin=np.array([s.origin for s in steps], dtype=str).reshape(-1),
            source_library=np.array([s.source_library for s in steps], dtype=str).reshape(-1),
            source_step=np.array([s.source_step for s in steps], dtype=np.int64),
            match_score=np.array([s.match_score for s in steps], dtype=float),
            end_feet=np.array([nan if s.end_feet is None else s.end_feet for s in steps]).reshape(-1, 4, 3),
            planned_body=np.array([np.full(4, np.nan) if s.planned_body is None else s.planned_body
                                   for s in steps]).reshape(-1, 4),
        )
        sizes = {len(s.feature) for s in steps if s.feature is not None}
        if len(sizes) > 1:
            raise LibraryError(f"{path}: steps carry features of different lengths {sorted(sizes)}")
        if sizes:
            if self.feature_info is None:
                raise LibraryError(f"{path}: steps carry height features but the library has no "
                                   f"feature_info (grid and basis); use planner.features.attach_features")
            size = sizes.pop()
            arrays["feature"] = np.array([np.full(size, np.nan) if s.feature is None else s.feature
                                          for s in steps]).reshape(-1, size)
            arrays["feature_mean"] = np.array([s.feature_mean if s.feature is not None else np.nan
                                               for s in steps], dtype=float)
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as f:
                np.savez_compressed(f, **arrays)
        return path

    @staticmethod
    def load(path) -> "Library":
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
        except FileNotFoundError:
            raise LibraryError(f"{path}: library file not found") from None
        except (zipfile.BadZipFile, EOFError, ValueError, OSError, RuntimeError, zlib.error) as e:
            # RuntimeError: zipfile's answer to a member whose flags say it is encrypted.
            raise LibraryError(f"{path}: not a readable library file (truncated or corrupt?): {e}") from None
        if "header" not in data:
            raise LibraryError(f"{path}: no header; not a trajlib library file")
        try:
            header = json.loads(str(data["header"]))
        except json.JSONDecodeError as e:
            raise LibraryError(f"{path}: header is not JSON: {e}") from None
        if header.get("format") != FORMAT:
            raise LibraryError(f"{path}: format {header.get('format')!r}, expected {FORMAT!r}")
        if header.get("version") not in READ_VERSIONS:
            raise LibraryError(f"{path}: library format version {header.get('version')}, this trajlib "
                               f"reads versions {', '.join(map(str, READ_VERSIONS))}")
        need = ("offsets", "start_feet", "start_body_pos", "start_body_quat", "start_q", "t", "q",
                "body_pos", "body_quat", "stance", "origin", "source_library", "source_step", "match_score")
        missing = [k for k in need if k not in data]
        if missing:
            raise LibraryError(f"{path}: missing arrays {missing}")
        off = data["offsets"]
        nsteps = int(header.get("nsteps", -1))
        if len(off) != nsteps + 1 or off[0] != 0 or np.any(np.diff(off) < 0) or off[-1] != len(data["t"]):
            raise LibraryError(f"{path}: step offsets do not match {nsteps} steps of {len(data['t'])} samples")
        steps = []
        # Written by earlier versions without them: no step carries footholds of its own.
        end_feet = data.get("end_feet", np.full((nsteps, 4, 3), np.nan))
        planned_body = data.get("planned_body", np.full((nsteps, 4), np.nan))
        feature, feature_mean = data.get("feature"), data.get("feature_mean")
        if feature is not None and (feature.ndim != 2 or len(feature) != nsteps or feature_mean is None
                                    or feature_mean.shape != (nsteps,)):
            raise LibraryError(f"{path}: feature arrays do not match {nsteps} steps")
        if feature is not None:
            g = (header.get("feature") or {}).get("grid") or {}
            if int(g.get("nx", 0)) * int(g.get("ny", 0)) != feature.shape[1]:
                raise LibraryError(f"{path}: stored features of {feature.shape[1]} values, but the header's "
                                   f"feature grid is {g or 'missing'}")
        try:
            for k in range(nsteps):
                a, b = off[k], off[k + 1]
                steps.append(Step(
                    data["start_feet"][k], data["start_body_pos"][k], data["start_body_quat"][k],
                    data["start_q"][k], data["t"][a:b], data["q"][a:b], data["body_pos"][a:b],
                    data["body_quat"][a:b], data["stance"][a:b], str(data["origin"][k]),
                    str(data["source_library"][k]), int(data["source_step"][k]),
                    float(data["match_score"][k]),
                    None if np.isnan(end_feet[k]).all() else end_feet[k],
                    None if np.isnan(planned_body[k]).all() else planned_body[k],
                    None if feature is None or np.isnan(feature[k]).all() else feature[k],
                    float("nan") if feature is None else float(feature_mean[k])))
        except (IndexError, ValueError, LibraryError) as e:
            raise LibraryError(f"{path}: step {len(steps)} is inconsistent: {e}") from None
        goal = header.get("goal")
        return Library(steps, header.get("name", ""), header.get("terrain", ""),
                       header.get("source", ""), header.get("meta", {}), int(header.get("plan_id", 0)),
                       None if goal is None else np.asarray(goal, float),
                       float(header.get("goal_tolerance", 0.0)), header.get("feature"))

    # ------------------------------------------------------------ LCM (PLAN)

    def to_lcm(self, utime: int = 0):
        from lcmtypes import library_t, step_t
        msg = library_t()
        msg.utime = utime
        msg.name, msg.terrain, msg.source = self.name, self.terrain, self.source
        msg.meta_json = json.dumps(self.meta)
        msg.plan_id = int(self.plan_id)
        msg.goal = [0.0] * 3 if self.goal is None else [float(v) for v in self.goal]
        msg.goal_tolerance = 0.0 if self.goal is None else float(self.goal_tolerance)
        msg.steps = []
        for i, s in enumerate(self.steps):
            m = step_t()
            m.index = i
            m.origin, m.source_library = s.origin, s.source_library
            m.source_step, m.match_score = int(s.source_step), float(s.match_score)
            m.start_feet = s.start_feet.tolist()
            m.start_body_pos = s.start_body_pos.tolist()
            m.start_body_quat = s.start_body_quat.tolist()
            m.start_q = s.start_q.tolist()
            m.n = s.n
            m.t = s.t.tolist()
            m.q = s.q.tolist()
            m.body_pos = s.body_pos.tolist()
            m.body_quat = s.body_quat.tolist()
            m.stance = s.stance.tolist()
            m.has_end_feet = s.end_feet is not None
            m.end_feet = (s.end_feet if s.end_feet is not None else np.zeros((4, 3))).tolist()
            m.planned_body = (s.planned_body if s.planned_body is not None else np.zeros(4)).tolist()
            msg.steps.append(m)
        msg.nsteps = len(msg.steps)
        return msg

    @staticmethod
    def from_lcm(msg) -> "Library":
        steps = [Step(m.start_feet, m.start_body_pos, m.start_body_quat, m.start_q, m.t, m.q,
                      m.body_pos, m.body_quat, m.stance, m.origin, m.source_library,
                      m.source_step, m.match_score, m.end_feet if m.has_end_feet else None,
                      m.planned_body if m.has_end_feet else None) for m in msg.steps]
        goal = np.asarray(msg.goal, float) if msg.goal_tolerance > 0 else None
        return Library(steps, msg.name, msg.terrain, msg.source,
                       json.loads(msg.meta_json) if msg.meta_json else {}, int(msg.plan_id), goal,
                       float(msg.goal_tolerance))
