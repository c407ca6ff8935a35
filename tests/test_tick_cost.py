"""The executor tick made cheaper: each faster per-tick function against the formula it
replaced, on random inputs. Most are the same arithmetic in another form and must agree
exactly; the closed-form statics agree with the least-squares solver to round-off."""

import math

import numpy as np
import pytest
from test_executor_core import STAND, PerfectRobot, run

from common.frames import (
    Pose,
    quat_from_rpy,
    quat_normalize,
    quat_to_matrix,
    quat_to_rpy,
)
from common.kinematics import feet_body, leg_fk
from common.model import load_model, standing_pose
from executor.core import ExecutorConfig, ExecutorCore
from executor.gait import GAIT_PRESETS, GaitConfig, ccw, stability_margin
from executor.safety import JointCommand, SafetyConfig, post_check
from executor.statics import (
    _stance_forces_lstsq,
    gravity_torques,
    leg_jacobian,
    stance_forces,
)
from lcmtypes import joint_command_t

MODEL = load_model()


def test_closed_form_stance_forces_match_least_squares():
    rng = np.random.default_rng(1)
    w = MODEL.total_mass * 9.81
    worst = 0.0
    for k in range(3000):
        feet = rng.uniform(-0.15, 0.15, (4, 2))
        com = rng.uniform(-0.1, 0.1, 2)
        stance = rng.random(4) < (0.75 if k % 3 else 0.4)
        if k % 50 == 0:                      # feet on a line: the general solver, as before
            feet[:, 1] = 0.02 + 1e-9 * rng.standard_normal(4)
        new, old = stance_forces(com, feet, stance, w), _stance_forces_lstsq(com, feet, stance, w)
        worst = max(worst, float(np.abs(new - old).max()))
    assert worst < 1e-9 * w


def _gravity_torques_matrix(q, body, stance, model, com_xy=None):
    """gravity_torques as it was: arrays, lstsq and -J^T f per leg."""
    q = np.asarray(q, float)
    R = body.R
    pj = [leg_jacobian(leg, q[3 * leg:3 * leg + 3], model) for leg in range(4)]
    feet = np.array([p for p, _ in pj]) @ R.T + body.pos
    f_z = _stance_forces_lstsq(body.pos[:2] if com_xy is None else com_xy, feet[:, :2], np.asarray(stance, bool),
                               model.total_mass * 9.81)
    tau = np.zeros(12)
    down = R.T @ np.array([0.0, 0.0, 1.0])
    for leg in range(4):
        if f_z[leg] > 0:
            tau[3 * leg:3 * leg + 3] = -pj[leg][1].T @ (f_z[leg] * down)
    return tau


def test_scalar_gravity_torques_match_the_matrix_formula():
    rng = np.random.default_rng(2)
    for k in range(500):
        q = standing_pose() + 0.2 * rng.standard_normal(12)
        body = Pose(rng.uniform(-1, 1, 3), quat_from_rpy(*rng.uniform(-0.3, 0.3, 3)))
        stance = rng.random(4) < 0.8
        com = None if k % 2 else body.pos[:2] + rng.normal(0.0, 0.03, 2)
        np.testing.assert_allclose(gravity_torques(q, body, stance, MODEL, com_xy=com),
                                   _gravity_torques_matrix(q, body, stance, MODEL, com_xy=com), rtol=0, atol=1e-9)


def test_scalar_kinematics_and_frames_are_the_array_formulas_exactly():
    rng = np.random.default_rng(3)
    for _ in range(500):
        q = rng.standard_normal(4) * rng.uniform(0.1, 10.0)
        w, x, y, z = (float(v) for v in quat_normalize(q))
        # The formula in libm's functions: the same bits. NumPy's own arctan2 and arcsin are
        # vectorised where the CPU has AVX-512 and differ from libm in the last bit there.
        roll = (2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
        sin_pitch = min(1.0, max(-1.0, 2 * (w * y - z * x)))
        yaw = (2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        rpy = quat_to_rpy(q)
        assert np.array_equal(rpy, [math.atan2(*roll), math.asin(sin_pitch), math.atan2(*yaw)])
        np.testing.assert_allclose(rpy, [np.arctan2(*roll), np.arcsin(sin_pitch), np.arctan2(*yaw)], rtol=0, atol=1e-14)
        assert np.array_equal(quat_to_matrix(q), quat_to_matrix(q[None])[0])
        j = standing_pose() + 0.3 * rng.standard_normal(12)
        assert np.array_equal(feet_body(j), [leg_fk(i, j[3 * i:3 * i + 3]) for i in range(4)])
    p = Pose(np.zeros(3), quat_from_rpy(0.1, -0.2, 0.3))
    assert np.array_equal(p.rpy, quat_to_rpy(p.quat)) and not p.rpy.flags.writeable


def _stability_margin_arrays(p, feet_xy):
    poly = ccw(feet_xy)
    m = np.inf
    for i in range(len(poly)):
        a, b = poly[i], poly[(i + 1) % len(poly)]
        e = b - a
        m = min(m, (e[0] * (p[1] - a[1]) - e[1] * (p[0] - a[0])) / np.hypot(*e))
    return m


def test_scalar_stability_margin_is_the_array_formula_exactly():
    rng = np.random.default_rng(4)
    for k in range(3000):
        feet = rng.standard_normal(([3, 4, 9][k % 3], 2)) * 0.1
        p = rng.standard_normal(2) * 0.1
        assert stability_margin(p, feet) == _stability_margin_arrays(p, feet)


def _post_check_clip(cfg, cmd):
    """post_check as it was: np.clip on each array."""
    lo, hi = MODEL.q_min + cfg.limit_margin, MODEL.q_max - cfg.limit_margin
    note = "set-points clamped to joint limits" if np.any(cmd.q_des < lo) or np.any(cmd.q_des > hi) else ""
    return (np.clip(cmd.q_des, lo, hi), np.clip(cmd.kp, 0.0, cfg.max_kp), np.clip(cmd.kd, 0.0, cfg.max_kd),
            np.clip(cmd.tau_ff, -MODEL.effort, MODEL.effort)), note


def test_post_check_clamps_as_np_clip_did():
    cfg = SafetyConfig()
    rng = np.random.default_rng(5)
    for k in range(300):
        c = JointCommand.zero()
        c.mode = joint_command_t.MODE_PD
        c.q_des = standing_pose() + (0.05 if k % 2 else 2.0) * rng.standard_normal(12)
        c.kp, c.kd = rng.uniform(-10, 80, 12), rng.uniform(-1, 3, 12)
        c.tau_ff = rng.uniform(-3, 3, 12)
        want, want_note = _post_check_clip(cfg, c)
        out, note = post_check(cfg, c)
        assert note == want_note
        for got, ref in zip((out.q_des, out.kp, out.kd, out.tau_ff), want):
            np.testing.assert_array_equal(got, ref)
    c.q_des[3] = np.inf
    assert post_check(cfg, c)[0].mode == joint_command_t.MODE_DAMP


def _zmp_ref_masks(g, times):
    """FlowGait._zmp_ref as it was: boolean masks over all the times for each phase."""
    out = np.empty((len(times), 2))
    out[:] = g.rest["zmp"] if not g.plans else g.plans[-1]["zmp"]
    done = np.zeros(len(times), bool)
    prev = None
    for p in g.plans:
        if prev is None:
            before = times < p["t0"]
            out[before & ~done] = p["zmp_from"]
            done |= before
        m = (times < p["t0"] + p["t_ds"]) & ~done
        s = np.clip((times[m] - p["t0"]) / p["t_ds_planned"], 0.0, 1.0)
        s = s * s * (3.0 - 2.0 * s)
        out[m] = p["zmp_from"] + s[:, None] * (p["zmp_in"] - p["zmp_from"])
        done |= m
        m = (times < p["t_end"]) & ~done
        s = np.clip((times[m] - p["t0"] - p["t_ds"]) / max(p["t_end"] - p["t0"] - p["t_ds"], 1e-6), 0.0, 1.0)
        out[m] = p["zmp_in"] + s[:, None] * (p["zmp"] - p["zmp_in"])
        done |= m
        prev = p
    return out


def walk_flow(seconds, ahead=True, check=None):
    """A flowing crawl walked on the perfect robot, planned between ticks; ahead=False: the
    tick computes everything itself (no gate or reference timeline prepared). The commands."""
    core = ExecutorCore(ExecutorConfig(gait=GaitConfig(**GAIT_PRESETS["flow"])))
    robot = PerfectRobot()
    out, t = run(core, robot, 0.0, 3.0)
    assert out.mode == STAND
    core.plan_in_background()
    g = core.gait
    if not ahead:
        g.prepare_ahead = False
    cmds = []
    for k in range(round(seconds / 0.01)):
        out = core.tick(robot.input(t + k * 0.01, teleop=(0.12, 0.0, 0.0), teleop_age=0.0))
        robot.apply(out)
        cmds.append(np.concatenate([out.command.q_des, out.command.tau_ff]))
        core.plan_ahead()
        if check is not None:
            check(g)
    return np.array(cmds), g


def test_zmp_reference_by_slices_equals_the_masks():
    rng = np.random.default_rng(6)
    seen = []

    def check(g):
        if g.plans and rng.random() < 0.2:
            times = g.preview_t + 0.01 * np.arange(0, 181) + rng.uniform(-0.5, 0.5)
            assert np.array_equal(g.zmp_ref(times), _zmp_ref_masks(g, times))
            seen.append(len(g.plans))
    walk_flow(4.0, check=check)
    assert len(seen) > 50 and max(seen) >= 2


def test_what_plan_ahead_prepares_is_what_the_tick_computes():
    # The lift gate's places and the ZMP reference timelines computed between ticks are the
    # tick's own results: the commands are the same bit for bit, and the ticks mostly take
    # them instead of sampling the reference themselves.
    cmds_self, g_self = walk_flow(6.0, ahead=False)
    cmds_ahead, g = walk_flow(6.0, ahead=True)
    np.testing.assert_array_equal(cmds_ahead, cmds_self)
    assert g.steps_done == g_self.steps_done >= 8

    def tick_samplings(ahead):
        n = {"tick": 0}

        def check(g):
            if "zmp_ref" in g.__dict__:
                return
            orig = g.zmp_ref

            def counted(times, plans=None, rest_zmp=None):
                n["tick"] += plans is None           # the tick's own call (plan_ahead passes copies)
                return orig(times, plans, rest_zmp)
            g.zmp_ref = counted
        walk_flow(4.0, ahead=ahead, check=check)
        return n["tick"]
    by_tick, by_tick_ahead = tick_samplings(False), tick_samplings(True)
    assert by_tick > 20 and by_tick_ahead < 0.3 * by_tick, (by_tick, by_tick_ahead)


@pytest.mark.parametrize("n", [0, 1, 2])
def test_stance_forces_with_fewer_than_three_feet_share_the_weight(n):
    stance = np.array([i < n for i in range(4)])
    f = stance_forces(np.zeros(2), np.zeros((4, 2)), stance, 12.0)
    np.testing.assert_array_equal(f, _stance_forces_lstsq(np.zeros(2), np.zeros((4, 2)), stance, 12.0))
