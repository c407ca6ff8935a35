"""The simulated world: the project's URDF in MuJoCo on a height-field terrain.

`World` builds the MuJoCo model (common.mujoco_model.robot_spec: URDF, free-floating base,
capsule lower legs) and adds the terrain as a MuJoCo height field made from a HeightMap,
the gearing's reflected inertia (armature), joint damping and friction, and contacts of the
robot's geoms with the terrain only (no self-collision). It steps the physics with joint
torques given from outside (the actuator emulation) and reads the state back.

`standing_start` places the robot standing on the terrain at (x, y, yaw): feet on the
ground, body level, the standing height above the mean ground height under the feet.
Everything here is in-process and socket-free.
"""

from __future__ import annotations

import logging
import math
import os
from dataclasses import dataclass

import numpy as np

from common.errors import KinematicsError, TerrainError
from common.frames import Pose
from common.kinematics import feet_body, ik_body
from common.model import JOINT_NAMES, LEGS, N_LEGS, RobotModel, load_model, standing_pose
from common.mujoco_model import JointMap, robot_spec
from common.terrain import HeightMap

from .config import PhysicsConfig

log = logging.getLogger(__name__)

#: Margin, metres, that a foot must keep from the terrain's edge at the start.
START_MARGIN = 0.02
#: Columns per side of the terrain patch under each foot, and the columns' depth, metres.
PATCH = 3
PATCH_DEPTH = 0.3


# ------------------------------------------------------------------ terrain -> hfield

@dataclass(frozen=True)
class HFieldData:
    """A HeightMap resampled for MuJoCo: normalised elevation, size and placement."""

    elevation: np.ndarray   # (nrow, ncol) in [0, 1]; row 0 at -y, column 0 at -x
    size: tuple             # (half x extent, half y extent, z range, base depth)
    centre: tuple           # world position of the hfield geom (x, y centre, z minimum)


def hfield_from_heightmap(hm: HeightMap, resolution: float, base_depth: float) -> HFieldData:
    """Resample `hm` onto a regular grid and normalise it the way MuJoCo wants it."""
    reg = hm.resampled(resolution)
    z = reg.z
    zmin, zmax = float(z.min()), float(z.max())
    zrange = zmax - zmin
    if zrange < 1e-6:                     # flat: MuJoCo needs a positive z range
        elevation = np.zeros_like(z)
        zrange = 1e-3
    else:
        elevation = (z - zmin) / zrange
    xmin, xmax, ymin, ymax = reg.extent
    return HFieldData(np.ascontiguousarray(elevation, dtype=np.float32),
                      (0.5 * (xmax - xmin), 0.5 * (ymax - ymin), zrange, base_depth),
                      (0.5 * (xmin + xmax), 0.5 * (ymin + ymax), zmin))


# ------------------------------------------------------------------ start pose

@dataclass(frozen=True)
class StartPose:
    body: Pose
    q: np.ndarray           # 12 joint angles with the feet on the ground
    feet: np.ndarray        # (4, 3) foot centres, world
    ground: np.ndarray      # (4,) terrain height under each foot
    stand_height: float     # body height above the mean ground height under the feet


def standing_height(model: RobotModel | None = None) -> float:
    """Body height above flat ground in the standing pose (foot centre depth + radius)."""
    model = model or load_model()
    return float(-feet_body(standing_pose(), model)[:, 2].mean() + model.foot_radius)


def foot_rest_height(hm: HeightMap, x: float, y: float, radius: float) -> float:
    """Height of a sphere's centre resting on the terrain at (x, y): the highest point of
    the surface under it plus what remains of the radius there."""
    r = np.linspace(0.0, radius, 4)[:, None]
    a = np.linspace(0.0, 2 * np.pi, 12, endpoint=False)[None, :]
    dx = (r * np.cos(a)).ravel()
    dy = (r * np.sin(a)).ravel()
    h = hm.height(x + dx, y + dy)
    return float(np.max(h + np.sqrt(np.maximum(radius ** 2 - dx ** 2 - dy ** 2, 0.0))))


def standing_start(hm: HeightMap, x: float, y: float, yaw: float, height_offset: float = 0.0,
                   model: RobotModel | None = None) -> StartPose:
    """The robot standing at (x, y, yaw): body level, feet at their nominal (x, y) resting on
    the terrain, body `standing_height` (+ offset) above the mean ground under the feet.

    Raises TerrainError when a foot would be off the map or the legs cannot reach the ground.
    """
    model = model or load_model()
    q0 = standing_pose()
    nominal = Pose.from_xyz_yaw(x, y, 0.0, yaw).apply(feet_body(q0, model))
    xmin, xmax, ymin, ymax = hm.extent
    for leg, (fx, fy, _) in enumerate(nominal):
        if not (xmin + START_MARGIN <= fx <= xmax - START_MARGIN
                and ymin + START_MARGIN <= fy <= ymax - START_MARGIN):
            raise TerrainError(
                f"start pose ({x:g}, {y:g}, yaw {yaw:g}) puts the {LEGS[leg]} foot at "
                f"({fx:.3f}, {fy:.3f}), off terrain '{hm.name}' of extent x {xmin:.3f}..{xmax:.3f}, "
                f"y {ymin:.3f}..{ymax:.3f} (keep {START_MARGIN} m from the edge); "
                f"choose another --start or a larger terrain")
    r = model.foot_radius
    rest = np.array([foot_rest_height(hm, fx, fy, r) for fx, fy, _ in nominal])
    ground = rest - r
    h = standing_height(model)
    body = Pose.from_xyz_yaw(x, y, float(ground.mean()) + h + height_offset, yaw)
    feet = nominal.copy()
    feet[:, 2] = rest
    try:
        q = ik_body(body.apply_inverse(feet), model)
    except KinematicsError as e:
        raise TerrainError(f"start pose ({x:g}, {y:g}, yaw {yaw:g}) on terrain '{hm.name}': the "
                           f"legs cannot reach the ground ({e}); choose another --start") from None
    return StartPose(body, q, feet, ground, h + height_offset)


# ------------------------------------------------------------------ world

@dataclass
class WorldState:
    """Ground truth at one instant (world frame; angular velocity in the world frame)."""

    time: float
    pos: np.ndarray
    quat: np.ndarray
    vel: np.ndarray
    omega: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    tau: np.ndarray
    foot_pos: np.ndarray     # (4, 3)
    foot_force: np.ndarray   # (4, 3) force of the terrain on each lower leg + foot
    contact: np.ndarray      # (4,) bool


class World:
    """MuJoCo LittleDog on a terrain; torques in, state out."""

    def __init__(self, terrain: HeightMap, physics: PhysicsConfig | None = None,
                 model: RobotModel | None = None):
        import mujoco
        self._mj = mujoco
        self.physics = physics or PhysicsConfig()
        self.terrain = terrain
        self.robot = model or load_model()
        self.hfield = hfield_from_heightmap(terrain, self.physics.hfield_resolution,
                                            self.physics.base_depth)
        spec = self._build_spec()
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        self.jm = JointMap(self.model)
        self.dofs = self.jm.qvel
        self.dt = float(self.model.opt.timestep)
        self.tau = np.zeros(12)
        self.held = False
        self._hold_qpos = None
        self._leg_of_geom = np.full(self.model.ngeom, -1, dtype=int)
        for leg, name in enumerate(LEGS):
            for g in (f"{name}_foot_col", f"{name}_lower_leg_col"):
                gid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, g)
                if gid < 0:
                    raise RuntimeError(f"MuJoCo model lacks geom {g}")
                self._leg_of_geom[gid] = leg
        self._force6 = np.zeros(6)
        self._init_views()
        self._init_patches()

    def _init_views(self):
        """Views into MjData (its arrays never move) for the per-step paths: slices where
        the joints' addresses are contiguous (they are for the project's model), so that
        reading q, qd and writing torques costs no fancy indexing."""
        d = self.data

        def view(arr, idx):
            idx = np.asarray(idx)
            if len(idx) and np.array_equal(idx, np.arange(idx[0], idx[0] + len(idx))):
                return arr[int(idx[0]):int(idx[0]) + len(idx)], True
            return None, False
        self._qv, ok_q = view(d.qpos, self.jm.qpos)
        self._qdv, ok_qd = view(d.qvel, self.dofs)
        self._tauv, ok_tau = view(d.qfrc_applied, self.dofs)
        self._views = ok_q and ok_qd and ok_tau
        self._xpos = d.xpos
        self._foot_ids = [int(b) for b in self.jm.foot_bodies]
        # Bodies whose external contact force (cfrc_ext) is the leg's: lower leg + foot.
        self._leg_bodies = [sorted({int(self.model.geom_bodyid[g]) for g in np.flatnonzero(self._leg_of_geom == leg)})
                            for leg in range(N_LEGS)]
        self._leg_body_pairs = None
        if all(len(b) == 2 for b in self._leg_bodies):
            self._leg_body_pairs = (np.array([b[0] for b in self._leg_bodies]),
                                    np.array([b[1] for b in self._leg_bodies]))

    def _build_spec(self):
        mj = self._mj
        p = self.physics
        spec = robot_spec(self.robot.urdf_path)
        spec.option.timestep = p.timestep
        spec.option.integrator = mj.mjtIntegrator.mjINT_IMPLICITFAST
        for j in spec.joints:
            if j.name in JOINT_NAMES:
                j.armature = p.armature_knee if j.name.endswith("knee") else p.armature_hip
                j.damping = [p.damping, 0.0, 0.0]   # MuJoCo 4: polynomial coefficients
                j.frictionloss = p.frictionloss
        friction = [p.friction, 0.005, 0.0001]
        solref = [p.contact_timeconst, 1.0]     # stiff, critically damped contacts
        # Collision bits. Robot geoms touch the terrain only (contype 1 / conaffinity 0
        # never pairs two robot geoms). A foot sphere touches only its own leg's contact
        # patch (bit 1 + leg); legs and body touch the height field (bit 0).
        for g in spec.geoms:
            leg = next((i for i, n in enumerate(LEGS) if g.name == f"{n}_foot_col"), None)
            if leg is not None:
                g.contype = 1 << (1 + leg)
            elif g.name.endswith("_lower_leg_col") or p.body_collides:
                g.contype = 1
            else:
                g.contype = 0
            g.conaffinity = 0
            g.condim = p.condim
            g.friction = friction
            g.solref = solref
        hf = self.hfield
        nrow, ncol = hf.elevation.shape
        spec.add_hfield(name="terrain", size=list(hf.size), nrow=nrow, ncol=ncol,
                        userdata=hf.elevation.ravel().tolist())
        spec.worldbody.add_geom(name="terrain", type=mj.mjtGeom.mjGEOM_HFIELD, hfieldname="terrain",
                                pos=list(hf.centre), contype=0, conaffinity=1, condim=p.condim,
                                friction=friction, solref=solref, rgba=[0.55, 0.5, 0.45, 1])
        # Foot contact patches: PATCH x PATCH terrain columns under each foot, one mocap
        # body each, moved as the foot moves (see _update_patches). Sphere-box contacts
        # are analytic and give one to four contacts a foot; MuJoCo's sphere-height-field
        # contact gives dozens and costs ten times as much (docs/sim.md).
        c = p.patch_cell
        off = (np.arange(PATCH) - PATCH // 2) * c
        for leg, name in enumerate(LEGS):
            b = spec.worldbody.add_body(name=f"{name}_patch", mocap=True, pos=[0, 0, -1])
            for k in range(PATCH * PATCH):
                b.add_geom(name=f"{name}_patch{k}", type=mj.mjtGeom.mjGEOM_BOX,
                           size=[c / 2, c / 2, PATCH_DEPTH / 2],
                           pos=[off[k % PATCH], off[k // PATCH], -PATCH_DEPTH / 2],
                           contype=0, conaffinity=1 << (1 + leg), condim=p.condim,
                           friction=friction, solref=solref, rgba=[0, 0, 0, 0], group=3)
        # The patch geoms move inside their body (their heights change), which the
        # precomputed per-body bounding-volume tree of the midphase would not know.
        spec.option.disableflags |= mj.mjtDisableBit.mjDSBL_MIDPHASE
        spec.worldbody.add_light(pos=[hf.centre[0], hf.centre[1], 3.0], dir=[0, 0, -1])
        spec.visual.global_.offwidth, spec.visual.global_.offheight = 1280, 960
        return spec

    def _init_patches(self):
        c = self.physics.patch_cell
        xmin, xmax, ymin, ymax = self.terrain.extent
        pad = PATCH + 1
        self._px0 = xmin - pad * c
        self._py0 = ymin - pad * c
        nx = int(np.ceil((xmax - xmin) / c)) + 2 * pad
        ny = int(np.ceil((ymax - ymin) / c)) + 2 * pad
        xc = self._px0 + (np.arange(nx) + 0.5) * c
        yc = self._py0 + (np.arange(ny) + 0.5) * c
        # Column height = terrain height at the column centre (edges clamp: the board
        # continues flat past its border, as HeightMap.height does).
        self._pgrid = self.terrain.height(xc[None, :], yc[:, None])
        self._pcells = [(-10**9, -10**9)] * N_LEGS      # (column, row) of each foot's cell
        self._porigin = np.array([self._px0, self._py0])
        self._inv_cell = 1.0 / c
        off = np.arange(PATCH) - PATCH // 2
        self._poff_x = np.tile(off, PATCH)            # k -> column offset
        self._poff_y = np.repeat(off, PATCH)          # k -> row offset
        mj = self._mj
        self._patch_mocap = np.array([self.model.body_mocapid[mj.mj_name2id(
            self.model, mj.mjtObj.mjOBJ_BODY, f"{n}_patch")] for n in LEGS])
        self._patch_geoms = np.array([[mj.mj_name2id(self.model, mj.mjtObj.mjOBJ_GEOM, f"{n}_patch{k}")
                                       for k in range(PATCH * PATCH)] for n in LEGS])

    def _update_patches(self):
        """Move each leg's patch under its foot when the foot has moved to another cell.

        Runs before every physics step, so the check is scalar (no numpy on 4 x 2 values);
        the re-placement itself happens only when a foot crosses a cell boundary."""
        xp = self._xpos
        x0, y0, inv = self._px0, self._py0, self._inv_cell
        pcells = self._pcells
        for leg, b in enumerate(self._foot_ids):
            cell = (math.floor((xp.item(b, 0) - x0) * inv), math.floor((xp.item(b, 1) - y0) * inv))
            if cell != pcells[leg]:
                self._place_patch(leg, cell)

    def _place_patch(self, leg: int, cell: tuple):
        c = self.physics.patch_cell
        self._pcells[leg] = cell
        ny, nx = self._pgrid.shape
        ix = np.clip(cell[0] + self._poff_x, 0, nx - 1)
        iy = np.clip(cell[1] + self._poff_y, 0, ny - 1)
        self.data.mocap_pos[self._patch_mocap[leg]] = (self._px0 + (cell[0] + 0.5) * c,
                                                       self._py0 + (cell[1] + 0.5) * c, 0.0)
        self.model.geom_pos[self._patch_geoms[leg], 2] = self._pgrid[iy, ix] - 0.5 * PATCH_DEPTH

    # -- state ------------------------------------------------------------------

    @property
    def time(self) -> float:
        return float(self.data.time)

    def reset(self, start: StartPose, hold: bool = False):
        """Put the robot at `start` at rest; `hold` freezes it there until `release()`."""
        mj = self._mj
        mj.mj_resetData(self.model, self.data)
        self.jm.set_state(self.data, start.q, start.body)
        self.data.qvel[:] = 0.0
        self.set_torque(np.zeros(12))
        mj.mj_forward(self.model, self.data)
        self._pcells = [(-10**9, -10**9)] * N_LEGS
        self._update_patches()
        mj.mj_forward(self.model, self.data)
        self.held = hold
        self._hold_qpos = self.data.qpos.copy()

    def save_state(self) -> dict:
        """Everything that decides how the world goes on from here: MuJoCo's integration state
        (mj_getState, mjSTATE_INTEGRATION: time, qpos, qvel, warm start, applied forces, the
        patches' mocap positions), the body positions the next step's patch placement reads
        (MuJoCo leaves them one step behind qpos), the patch columns' heights (they live in
        the model), the torque and the hold. For `restore_state`; restoring repeats a run
        bit for bit."""
        mj = self._mj
        sig = mj.mjtState.mjSTATE_INTEGRATION
        mjstate = np.empty(mj.mj_stateSize(self.model, sig))
        mj.mj_getState(self.model, self.data, mjstate, sig)
        return dict(mjstate=mjstate, xpos=self.data.xpos.copy(),
                    patch_z=self.model.geom_pos[self._patch_geoms, 2].copy(),
                    pcells=list(self._pcells), tau=self.tau.copy(), held=self.held,
                    hold_qpos=None if self._hold_qpos is None else self._hold_qpos.copy())

    def restore_state(self, saved: dict):
        """Put the world back where `save_state` found it (the same World: same model)."""
        mj = self._mj
        mj.mj_setState(self.model, self.data, saved["mjstate"], mj.mjtState.mjSTATE_INTEGRATION)
        self.data.xpos[:] = saved["xpos"]
        self.model.geom_pos[self._patch_geoms, 2] = saved["patch_z"]
        self._pcells = list(saved["pcells"])
        self.set_torque(saved["tau"].copy())
        self.held = saved["held"]
        self._hold_qpos = None if saved["hold_qpos"] is None else saved["hold_qpos"].copy()

    def release(self):
        if self.held:
            self.held = False
            log.info("robot released at sim time %.3f s", self.time)

    def set_torque(self, tau):
        self.tau = np.asarray(tau, float)
        if self._views:
            self._tauv[:] = self.tau
        else:
            self.data.qfrc_applied[self.dofs] = self.tau

    def step(self):
        if self.held:
            self.data.time += self.dt
            return
        self._update_patches()
        self._mj.mj_step(self.model, self.data)

    def joint_state(self):
        """(q, qd), copies."""
        d = self.data
        return d.qpos[self.jm.qpos], d.qvel[self.dofs]

    @property
    def leg_of_geom(self) -> np.ndarray:
        """Per MuJoCo geom, the leg (0..3) it belongs to, -1 for the body and the terrain."""
        return self._leg_of_geom

    @property
    def views_are_live(self) -> bool:
        """Whether joint_views() returns live views into MjData (else copies, to re-read)."""
        return self._views

    def joint_views(self):
        """(q, qd) as live views into MjData where possible (no copies): read them at
        once, they change with the next step."""
        if self._views:
            return self._qv, self._qdv
        return self.joint_state()

    def body_pose(self) -> Pose:
        a = self.jm.root_qpos
        qp = self.data.qpos
        return Pose(qp[a:a + 3].copy(), qp[a + 3:a + 7].copy())

    def contact_forces(self):
        """(force (4, 3), contact (4,)): the force of the terrain on each foot + lower leg
        (world frame) and whether that leg touches anything.

        The force is the force part of MuJoCo's cfrc_ext (mj_rnePostConstraint: every
        contact's force, mj_contactForce rotated out of the contact frame, added to geom2's
        body and subtracted from geom1's) summed over the leg's two bodies: the same
        quantity as a Python loop over the contacts, in one C call. Robot geoms collide with
        the terrain only, so every contact force on these bodies is the terrain's."""
        mj, m, d = self._mj, self.model, self.data
        contact = np.zeros(N_LEGS, dtype=bool)
        if not d.ncon:
            return np.zeros((N_LEGS, 3)), contact
        legs = self._leg_of_geom[d.contact.geom]
        legs = legs[legs >= 0]
        if not legs.size:
            return np.zeros((N_LEGS, 3)), contact
        contact[legs] = True
        mj.mj_rnePostConstraint(m, d)
        ext = d.cfrc_ext                     # zero on bodies without contacts
        if self._leg_body_pairs is not None:
            a, b = self._leg_body_pairs
            return ext[a, 3:6] + ext[b, 3:6], contact
        force = np.zeros((N_LEGS, 3))
        for leg in range(N_LEGS):
            for body in self._leg_bodies[leg]:
                force[leg] += ext[body, 3:6]
        return force, contact

    def state(self) -> WorldState:
        mj, d = self._mj, self.data
        a, v = self.jm.root_qpos, self.jm.root_qvel
        qpos, qvel = d.qpos, d.qvel
        quat = qpos[a + 3:a + 7].copy()
        force, contact = self.contact_forces()
        rot = np.empty(9)
        mj.mju_quat2Mat(rot, quat)
        q, qd = self.joint_views()
        return WorldState(
            time=float(d.time), pos=qpos[a:a + 3].copy(), quat=quat,
            vel=qvel[v:v + 3].copy(),
            omega=rot.reshape(3, 3) @ qvel[v + 3:v + 6],   # MuJoCo: body-frame omega
            q=q.copy(), qd=qd.copy(), tau=self.tau.copy(),
            foot_pos=self._xpos[self.jm.foot_bodies], foot_force=force, contact=contact)

    # -- pictures ----------------------------------------------------------------

    def snapshot(self, path, width: int = 960, height: int = 540) -> str | None:
        """Render the robot on the terrain to a PNG. Returns None on success or why not."""
        mj = self._mj
        try:
            renderer = mj.Renderer(self.model, height=height, width=width)
        except Exception as e:  # no GL context: EGL/OSMesa missing, no display, ...
            return (f"MuJoCo offscreen rendering is not available here "
                    f"(MUJOCO_GL={os.environ.get('MUJOCO_GL', 'unset')}): {e}")
        try:
            cam = mj.MjvCamera()
            cam.lookat[:] = self.body_pose().pos
            cam.distance, cam.azimuth, cam.elevation = 1.0, 135.0, -30.0
            renderer.update_scene(self.data, camera=cam)
            pixels = renderer.render()
        except Exception as e:
            return f"MuJoCo rendering failed: {e}"
        finally:
            renderer.close()
        _write_png(path, pixels)
        return None


def _write_png(path, rgb: np.ndarray):
    """A minimal PNG writer (zlib), so rendering needs no imaging library."""
    import struct
    import zlib
    h, w, _ = rgb.shape
    raw = b"".join(b"\x00" + rgb[r].tobytes() for r in range(h))

    def chunk(kind, data):
        return (struct.pack(">I", len(data)) + kind + data
                + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF))
    png = (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
           + chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b""))
    with open(path, "wb") as f:
        f.write(png)


def roll_pitch(quat) -> tuple[float, float]:
    from common.frames import quat_to_rpy
    r, p, _ = quat_to_rpy(quat)
    return float(r), float(p)


__all__ = ["World", "WorldState", "StartPose", "HFieldData", "hfield_from_heightmap",
           "standing_start", "standing_height", "foot_rest_height", "roll_pitch"]
