"""Robot model and kinematics: Pinocchio, MuJoCo and the closed form agree; IK inverts FK."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common.errors import KinematicsError
from common.frames import Pose, quat_from_rpy, quat_to_matrix
from common.kinematics import feet_body, feet_world, ik_body, leg_fk, leg_ik, pinocchio_model
from common.model import JOINT_NAMES, LEGS, load_model, standing_pose

MODEL = load_model()
FACTS_URDF_MASS = 2.7464   # FACTS.md: body 1.8 + 4 legs x 0.2366 kg


def random_q(rng):
    return rng.uniform(MODEL.q_min, MODEL.q_max)


def random_pose(rng):
    return Pose(rng.uniform(-1, 1, 3), quat_from_rpy(*rng.uniform(-np.pi, np.pi, 3)))


def test_total_mass_matches_facts():
    assert MODEL.total_mass == pytest.approx(FACTS_URDF_MASS, abs=1e-9)
    assert pinocchio_model().total_mass() == pytest.approx(FACTS_URDF_MASS, abs=1e-9)
    from common.mujoco_model import robot_spec
    m = robot_spec().compile()
    assert float(np.sum(m.body_mass)) == pytest.approx(FACTS_URDF_MASS, abs=1e-9)


def test_limits_and_torques_from_facts():
    for i, name in enumerate(JOINT_NAMES):
        if name.endswith("hip_roll"):
            assert (MODEL.q_min[i], MODEL.q_max[i]) == (-0.6, 0.6)
        front = name.startswith("front")
        if name.endswith("hip_pitch"):
            assert (MODEL.q_min[i], MODEL.q_max[i]) == ((-3.5, 2.4) if front else (-2.4, 3.5))
        if name.endswith("knee"):
            assert (MODEL.q_min[i], MODEL.q_max[i]) == ((-3.1, 1.0) if front else (-1.0, 3.1))
            # 1.022 N m/A at the 1.0 A of the hardware config file (docs/model.md)
            assert MODEL.effort[i] == pytest.approx(1.022, abs=0.01)
        else:
            assert MODEL.effort[i] == pytest.approx(1.70, abs=0.01)


def test_standing_height_matches_facts():
    feet = feet_body(standing_pose())
    height = -feet[:, 2].mean() + MODEL.foot_radius
    assert height == pytest.approx(0.146, abs=0.004)
    # Left feet on the left, front feet in front.
    assert np.all(feet[[0, 2], 1] > 0) and np.all(feet[[1, 3], 1] < 0)
    assert np.all(feet[[0, 1], 0] > 0) and np.all(feet[[2, 3], 0] < 0)


def test_pinocchio_mujoco_closed_form_agree():
    import mujoco
    from common.mujoco_model import JointMap, robot_spec
    m = robot_spec().compile()
    d = mujoco.MjData(m)
    jm = JointMap(m)
    pm = pinocchio_model()
    rng = np.random.default_rng(1)
    for _ in range(200):
        q, body = random_q(rng), random_pose(rng)
        jm.set_state(d, q, body)
        mujoco.mj_kinematics(m, d)
        p_mj = jm.feet_world(d)
        p_pin = pm.feet_world(q, body)
        p_cf = feet_world(q, body)
        np.testing.assert_allclose(p_pin, p_mj, atol=1e-9, rtol=0)
        np.testing.assert_allclose(p_cf, p_pin, atol=1e-9, rtol=0)


def test_jacobian_matches_finite_difference():
    pm = pinocchio_model()
    rng = np.random.default_rng(2)
    q = random_q(rng)
    J = pm.foot_jacobians(q)
    eps = 1e-7
    for j in range(12):
        dq = np.zeros(12)
        dq[j] = eps
        fd = (feet_body(q + dq) - feet_body(q - dq)) / (2 * eps)
        np.testing.assert_allclose(J[:, :, j], fd, atol=1e-6)
    # World-frame Jacobian is the body one rotated.
    body = random_pose(rng)
    Jw = pm.foot_jacobians(q, body, frame="world")
    np.testing.assert_allclose(Jw, np.einsum("ij,ljk->lik", body.R, J), atol=1e-9)


# In-limit joint angles where the knee is bent the LittleDog way: the lower leg folds
# backwards on front legs, forwards on back legs (knee beyond the straight-leg angle, which
# is -/+0.263 rad because the foot sits off the knee axis). The closed form picks that branch.
KNEE_STRAIGHT = 0.2627
def leg_q(leg):
    i = 3 * leg
    front = LEGS[leg].startswith("front")
    knee = st.floats(-3.0, -KNEE_STRAIGHT - 0.05) if front else st.floats(KNEE_STRAIGHT + 0.05, 3.0)
    return st.tuples(st.floats(-0.6, 0.6), st.floats(float(MODEL.q_min[i + 1]), float(MODEL.q_max[i + 1])), knee)


def below_hip(leg, q, foot):
    """Foot below the hip in the rolled leg plane: the branch the closed form prefers."""
    d = quat_to_matrix(quat_from_rpy(q[0], 0.0, 0.0)).T @ (foot - MODEL.legs[leg].hip)
    return d[2] < -0.005


@settings(max_examples=400, deadline=None)
@given(leg=st.integers(0, 3), data=st.data())
def test_ik_inverts_fk(leg, data):
    q = np.array(data.draw(leg_q(leg)))
    foot = leg_fk(leg, q)
    q2 = leg_ik(leg, foot)
    # Always: the solution reaches the target and is within the limits.
    np.testing.assert_allclose(leg_fk(leg, q2), foot, atol=1e-9)
    assert MODEL.in_limits(np.r_[np.zeros(3 * leg), q2, np.zeros(9 - 3 * leg)]).all()
    # With the foot below the hip (every walking pose) the solution is unique: q itself.
    # Folded up over the hip, a second in-limit roll reaches the same point.
    if below_hip(leg, q, foot):
        np.testing.assert_allclose(q2, q, atol=1e-7)


def test_ik_inverts_fk_over_walking_poses():
    rng = np.random.default_rng(5)
    n = 0
    for _ in range(20000):
        q = random_q(rng)
        feet = feet_body(q)
        ok = all(below_hip(i, q[3 * i:3 * i + 3], feet[i]) for i in range(4)) and \
            all((q[3 * i + 2] < -KNEE_STRAIGHT - 0.05) if i < 2 else (q[3 * i + 2] > KNEE_STRAIGHT + 0.05) for i in range(4))
        if ok:
            n += 1
            np.testing.assert_allclose(ik_body(feet), q, atol=1e-7)
    assert n > 200


def test_ik_out_of_reach_names_the_leg():
    with pytest.raises(KinematicsError, match="front_left.*out of reach"):
        leg_ik(0, [0.1, 0.07, -0.5])


def test_ik_out_of_limits_names_the_joint():
    # Straight out sideways needs a hip roll far beyond 0.6 rad.
    with pytest.raises(KinematicsError, match="front_right_hip_roll"):
        leg_ik(1, [0.101, -0.2, -0.02])


def test_ik_world_roundtrip_standing():
    body = Pose(np.array([0.3, 0.2, 0.15]), quat_from_rpy(0.05, -0.1, 0.7))
    q = standing_pose()
    from common.kinematics import ik_world
    np.testing.assert_allclose(ik_world(feet_world(q, body), body), q, atol=1e-9)
    np.testing.assert_allclose(ik_body(feet_body(q)), q, atol=1e-12)


def test_knee_fk_is_the_chain_up_to_the_knee():
    """Pinned by the URDF geometry: at zero angles the knee is hip + the two offsets; the
    lower leg (knee to foot) keeps its length; the knee angle does not move the knee."""
    from common.kinematics import knee_fk
    m = load_model()
    rng = np.random.default_rng(3)
    for leg in range(4):
        g = m.legs[leg]
        assert np.allclose(knee_fk(leg, [0.0, 0.0, 0.0]), g.hip + g.pitch_offset + g.knee_offset)
        for _ in range(20):
            q = rng.uniform(-1.0, 1.0, 3)
            k = knee_fk(leg, q)
            assert np.linalg.norm(leg_fk(leg, q) - k) == pytest.approx(np.linalg.norm(g.foot_offset), abs=1e-12)
            assert np.allclose(knee_fk(leg, q + [0.0, 0.0, 0.5]), k)
