"""Frame conventions (common/frames.py): golden vectors for the NED/world conversion and the
stance's local frame, worked out by hand (in the comments), not by the code under test; then
properties (round trips, the scalar path against the array functions, rigid motions)."""

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from common.errors import FrameError
from common.frames import (MocapFrame, Pose, ned_points_to_zup, quat_conjugate, quat_from_rpy,
                           quat_multiply, quat_normalize, quat_to_matrix, stance_frame)

C15, S15 = math.cos(math.radians(15)), math.sin(math.radians(15))
C10, S10 = math.cos(math.radians(10)), math.sin(math.radians(10))
C85, S85 = math.cos(math.radians(85)), math.sin(math.radians(85))
C5, S5 = math.cos(math.radians(5)), math.sin(math.radians(5))
H = math.sqrt(0.5)


def origin(pos, quat):
    return MocapFrame(Pose(np.array(pos, float), np.array(quat, float)))


# (mocap frame origin in the world, world pose, the NED pose the mocap system reports).
# NED of the mocap z-up frame is a rotation of pi about x: position (x, -y, -z), and a
# rotation about an axis (ax, ay, az) becomes one by the same angle about (ax, -ay, -az).
GOLDEN = [
    # 1. origin at the world's: only the axes flip; the identity attitude stays identity.
    ("identity, at rest", origin([0, 0, 0], [1, 0, 0, 0]),
     ([1.0, 2.0, 3.0], [1, 0, 0, 0]), ([1.0, -2.0, -3.0], [1, 0, 0, 0])),
    # 2. yaw +30 deg about z (up) is yaw -30 deg about NED z (down).
    ("identity, yaw 30 deg", origin([0, 0, 0], [1, 0, 0, 0]),
     ([0.0, 0.0, 0.5], [C15, 0, 0, S15]), ([0.0, 0.0, -0.5], [C15, 0, 0, -S15])),
    # 3. roll keeps its sign (x is shared), pitch +20 deg about y is -20 deg about NED y.
    ("identity, roll 20 deg", origin([0, 0, 0], [1, 0, 0, 0]),
     ([0.2, 0.0, 0.0], [C10, S10, 0, 0]), ([0.2, 0.0, 0.0], [C10, S10, 0, 0])),
    ("identity, pitch 20 deg", origin([0, 0, 0], [1, 0, 0, 0]),
     ([0.0, 0.3, 0.0], [C10, 0, S10, 0]), ([0.0, -0.3, 0.0], [C10, 0, -S10, 0])),
    # 4. the simulator's frame (config/mocap_sim.toml): at (2, 1, 0), yaw 90 deg. The body at
    # (1, 2, 0.15) is (-1, 1, 0.15) from the origin; rotated by -90 deg: (1, 1, 0.15) in the
    # mocap z-up frame; NED (1, -1, -0.15). Its yaw 0 is yaw -90 in the mocap frame, +90 in NED.
    ("sim frame", origin([2, 1, 0], [H, 0, 0, H]),
     ([1.0, 2.0, 0.15], [1, 0, 0, 0]), ([1.0, -1.0, -0.15], [H, 0, 0, H])),
    # 5. origin at (3, 0, 0), yaw 180 deg: (1, 0.5, 0.2) is (-2, 0.5, 0.2) from it, (2, -0.5,
    # 0.2) in the mocap frame, NED (2, 0.5, -0.2); yaw 10 deg is -170 there, +170 in NED.
    ("yaw 180 frame", origin([3, 0, 0], [0, 0, 0, 1]),
     ([1.0, 0.5, 0.2], [C5, 0, 0, S5]),
     ([2.0, 0.5, -0.2], [C85, 0, 0, S85])),
    # 6. a mocap frame upside down (origin rotated pi about x, at (0.5, -0.25, 1)): its NED
    # axes are the world's, so positions are world minus origin; the attitude gains the body
    # flip: roll 60 deg then pi about x is roll 240 = -120 deg, (cos 60, -sin 60, 0, 0).
    ("upside-down frame", origin([0.5, -0.25, 1.0], [0, 1, 0, 0]),
     ([1.0, 0.25, 0.5], [math.cos(math.radians(30)), 0.5, 0, 0]),
     ([0.5, 0.5, -0.5], [0.5, -math.sin(math.radians(60)), 0, 0])),
]


@pytest.mark.parametrize("name,frame,world,ned", GOLDEN, ids=[g[0] for g in GOLDEN])
def test_golden_world_to_ned(name, frame, world, ned):
    got = frame.world_to_ned(Pose(np.array(world[0]), np.array(world[1], float)))
    np.testing.assert_allclose(got.pos, ned[0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(got.quat, ned[1], rtol=0, atol=1e-12)


@pytest.mark.parametrize("name,frame,world,ned", GOLDEN, ids=[g[0] for g in GOLDEN])
def test_golden_ned_to_world(name, frame, world, ned):
    got = frame.ned_to_world(Pose(np.array(ned[0]), np.array(ned[1], float)))
    np.testing.assert_allclose(got.pos, world[0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(got.quat, world[1], rtol=0, atol=1e-12)     # w >= 0 both ways


def test_golden_to_world_zup_and_offset():
    # z-up source: no flip, only the origin. Sim frame (2, 1, 0), yaw 90: (1, 1, 0.15) -> (1, 2, 0.15).
    f = origin([2, 1, 0], [H, 0, 0, H])
    got = f.to_world([1.0, 1.0, 0.15], [1, 0, 0, 0], "zup")
    np.testing.assert_allclose(got.pos, [1.0, 2.0, 0.15], atol=1e-12)
    np.testing.assert_allclose(got.quat, [H, 0, 0, H], atol=1e-12)
    # A body 3 cm below the markers, turned 90 deg: in the world (yaw 90) 3 cm down and yaw 180.
    got = f.to_world([1.0, 1.0, 0.15], [1, 0, 0, 0], "zup", Pose(np.array([0, 0, -0.03]), np.array([H, 0, 0, H])))
    np.testing.assert_allclose(got.pos, [1.0, 2.0, 0.12], atol=1e-12)
    np.testing.assert_allclose(got.quat, [0, 0, 0, 1], atol=1e-12)


def test_ned_points_and_bad_input():
    np.testing.assert_array_equal(ned_points_to_zup([[1.0, 2.0, 3.0], [0.0, -1.0, 0.5]]),
                                  [[1.0, -2.0, -3.0], [0.0, 1.0, -0.5]])
    f = origin([0, 0, 0], [1, 0, 0, 0])
    with pytest.raises(ValueError, match="cannot be normalised"):
        f.ned_to_world(Pose(np.zeros(3), np.zeros(4)))
    with pytest.raises(ValueError, match="cannot be normalised"):
        f.world_to_ned(Pose(np.zeros(3), np.array([math.nan, 0, 0, 0])))
    with pytest.raises(ValueError, match="'ned' or 'zup'"):
        f.to_world([0, 0, 0], [1, 0, 0, 0], "enu")


# -- properties ------------------------------------------------------------------------------

angles = st.floats(-3.2, 3.2)
coords = st.floats(-50, 50)
poses = st.builds(lambda p, r: Pose(np.array(p), quat_from_rpy(*r)),
                  st.lists(coords, min_size=3, max_size=3), st.lists(angles, min_size=3, max_size=3))
F_X = np.array([0.0, 1.0, 0.0, 0.0])     # the NED flip, a rotation of pi about x


def same_rotation(a, b, tol=1e-9):
    return min(np.abs(a - b).max(), np.abs(a + b).max()) < tol


@settings(max_examples=300, deadline=None)
@given(poses, poses)
def test_round_trips(frame_origin, body):
    f = MocapFrame(frame_origin)
    back = f.ned_to_world(f.world_to_ned(body))
    np.testing.assert_allclose(back.pos, body.pos, atol=1e-9)
    assert same_rotation(back.quat, body.quat)
    ned = f.world_to_ned(body)
    again = f.world_to_ned(f.ned_to_world(ned))
    np.testing.assert_allclose(again.pos, ned.pos, atol=1e-9)
    np.testing.assert_allclose(again.quat, ned.quat, atol=1e-9)
    assert ned.quat[0] >= 0 and abs(np.linalg.norm(ned.quat) - 1) < 1e-12


@settings(max_examples=300, deadline=None)
@given(poses, poses, poses)
def test_scalar_path_matches_the_array_functions(frame_origin, src, offset):
    # Reference from Pose.compose and the matrix / quaternion array functions.
    f = MocapFrame(frame_origin)
    zup = Pose(ned_points_to_zup(src.pos), quat_multiply(quat_multiply(F_X, src.quat), quat_conjugate(F_X)))
    want = frame_origin.compose(zup).compose(offset)
    got = f.to_world(src.pos, src.quat, "ned", offset)
    np.testing.assert_allclose(got.pos, want.pos, atol=1e-9)
    assert same_rotation(got.quat, want.quat) and got.quat[0] >= 0
    local = frame_origin.inverse().compose(src)
    ned = f.world_to_ned(src)
    np.testing.assert_allclose(ned.pos, quat_to_matrix(F_X) @ local.pos, atol=1e-9)
    assert same_rotation(ned.quat, quat_normalize(quat_multiply(quat_multiply(F_X, local.quat), F_X)))


# -- the stance's local frame ------------------------------------------------------------------

def test_stance_frame_golden():
    # A rectangle 0.2 x 0.1 m centred on the origin, front towards +x: yaw 0, origin 0.
    rect = np.array([[0.1, 0.05, 0.0], [0.1, -0.05, 0.0], [-0.1, 0.05, 0.0], [-0.1, -0.05, 0.0]])
    fr = stance_frame(rect)
    assert (fr.x, fr.y, fr.z, fr.yaw) == pytest.approx((0, 0, 0, 0), abs=1e-12)
    # The same turned 90 deg left (x -> y) and lifted: front feet at y = +0.1, yaw pi/2;
    # heights 0.01..0.04 average 0.025.
    turned = np.array([[-0.05, 0.1, 0.01], [0.05, 0.1, 0.02], [-0.05, -0.1, 0.03], [0.05, -0.1, 0.04]]) + [1, 2, 0]
    fr = stance_frame(turned)
    assert (fr.x, fr.y, fr.z, fr.yaw) == pytest.approx((1, 2, 0.025, math.pi / 2), abs=1e-12)
    # A skewed stance: front centre (1, 1), rear centre (0, 0): x along the diagonal, 45 deg;
    # the origin is the mean of all four feet, (0.5, 0.5, 0.1).
    skew = np.array([[1.2, 0.9, 0.1], [0.8, 1.1, 0.1], [0.1, -0.1, 0.1], [-0.1, 0.1, 0.1]])
    fr = stance_frame(skew)
    assert (fr.x, fr.y, fr.z, fr.yaw) == pytest.approx((0.5, 0.5, 0.1, math.pi / 4), abs=1e-12)
    np.testing.assert_allclose(fr.pose().pos, [0.5, 0.5, 0.1], atol=1e-12)
    np.testing.assert_allclose(fr.pose().quat, quat_from_rpy(0, 0, math.pi / 4), atol=1e-12)


def test_stance_frame_without_an_x_axis_is_an_error():
    square = np.array([[0.1, 0.0, 0.0], [-0.1, 0.0, 0.0], [0.1, 0.0, 0.0], [-0.1, 0.0, 0.0]])
    with pytest.raises(FrameError, match="no x axis"):
        stance_frame(square)


def _wrap(a):
    return (a + math.pi) % (2 * math.pi) - math.pi


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-0.05, 0.05), min_size=12, max_size=12), st.floats(-3.1, 3.1),
       st.lists(st.floats(-10, 10), min_size=3, max_size=3))
def test_stance_frame_moves_with_the_feet(noise, yaw, shift):
    base = np.array([[0.1, 0.05, 0.0], [0.1, -0.05, 0.0], [-0.1, 0.05, 0.0], [-0.1, -0.05, 0.0]])
    feet = base + np.reshape(noise, (4, 3))
    fr = stance_frame(feet)
    c, s = math.cos(yaw), math.sin(yaw)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    moved = stance_frame(feet @ R.T + shift)
    o = R @ [fr.x, fr.y, fr.z] + shift
    assert (moved.x, moved.y, moved.z) == pytest.approx(tuple(o), abs=1e-9)
    assert abs(_wrap(moved.yaw - fr.yaw - yaw)) < 1e-9
    # Leg order matters: swapping front and rear turns the frame around.
    assert abs(_wrap(stance_frame(feet[[2, 3, 0, 1]]).yaw - fr.yaw - math.pi)) < 1e-9
