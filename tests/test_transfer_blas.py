"""The fast matcher's small products and the vectorised step placement change no result
(issue 13, point 7: transfer speed)."""

import numpy as np
import pytest

from common.frames import Pose, quat_multiply, quat_normalize
from common.terrain import load_terrain
from planner import synthetic
from planner.features import PCABasis
from planner.transfer import (CandidateSpec, best_matches, chunked_products, chunked_project, fast_candidates,
                              reference_candidates, step_features)


def test_chunked_products_are_the_product():
    rng = np.random.default_rng(5)
    for m, n in ((171, 6600), (3, 10), (1, 1), (40, 0)):
        A, P = rng.standard_normal((m, 32)), rng.standard_normal((n, 32))
        assert np.allclose(chunked_products(A, P), A @ P.T, rtol=1e-13, atol=1e-13)


def test_chunked_projection_is_the_projection():
    basis = PCABasis.load()
    w = np.random.default_rng(6).normal(0, 0.02, (700, basis.components.shape[1]))
    assert np.allclose(chunked_project(basis, w), basis.project(w), rtol=1e-12, atol=1e-15)


def test_transformed_is_the_rigid_motion_bit_for_bit():
    hm = load_terrain("rocks1")
    lib = synthetic.standing_library(hm, synthetic.random_poses(hm, 3, seed=2))
    q = np.array([0.9, 0.1, -0.2, 0.3])
    T = Pose(np.array([0.4, -0.1, 0.05]), q / np.linalg.norm(q))
    for st in lib.steps:
        new = st.transformed(T, origin="transferred", source_step=4, match_score=0.5)
        assert np.array_equal(new.start_feet, T.apply(st.start_feet))
        assert np.array_equal(new.body_pos, T.apply(st.body_pos))
        assert np.array_equal(new.start_body_quat, quat_normalize(quat_multiply(T.quat, st.start_body_quat)))
        assert np.array_equal(new.body_quat, quat_normalize(quat_multiply(T.quat, st.body_quat)))
        assert np.array_equal(new.q, st.q) and new.origin == "transferred" and new.source_step == 4
        assert new.feature is None and np.isnan(new.feature_mean)


@pytest.mark.parametrize("course", ["flat", "rocks1,flat", "logs1", "real:B"])
def test_fast_matches_are_the_references(course, maybe_shared_terrain):
    """The same winners, ties on flat ground included, on several boards."""
    if course.startswith("real:") and maybe_shared_terrain is None:
        pytest.skip("no shared LittleDog terrain")
    hm = load_terrain(course, str(maybe_shared_terrain) if maybe_shared_terrain else None)
    basis = PCABasis.load()
    src = load_terrain("rocks1,logs1")
    lib = synthetic.standing_library(src, synthetic.random_poses(src, 10, seed=11))
    feats = [f for f in step_features(lib.steps, src, basis) if not isinstance(f, str)]
    spec = CandidateSpec(xy_step=0.02, yaw_step=np.radians(15))
    fast = best_matches(feats, fast_candidates(hm, basis, spec))
    ref = best_matches(feats, reference_candidates(hm, basis, spec))
    assert fast[1] == ref[1] > 0
    assert np.array_equal(fast[0][:, :3], ref[0][:, :3])
    assert np.allclose(fast[0][:, 3:], ref[0][:, 3:], rtol=1e-9, atol=1e-12)


def test_transfer_pose_is_the_composition_of_the_frames():
    """transfer_pose writes F_match o F_step^-1 out: the same motion as composing the Poses."""
    from common.frames import LocalFrame
    from planner.transfer import Match, StepFeature, transfer_pose
    rng = np.random.default_rng(8)
    for _ in range(50):
        f = StepFeature(LocalFrame(*rng.uniform(-2, 2, 3), rng.uniform(-3.1, 3.1)), 0.02, np.zeros(32))
        m = Match(*rng.uniform(-2, 2, 2), rng.uniform(-3.1, 3.1), 0.001, 0.15)
        got = transfer_pose(f, m)
        want = LocalFrame(m.x, m.y, m.mean + (f.frame.z - f.mean), m.yaw).pose().compose(f.frame.pose().inverse())
        p = rng.uniform(-1, 1, (8, 3))
        assert np.allclose(got.apply(p), want.apply(p), rtol=0, atol=1e-14)
        assert np.allclose(got.quat, want.quat, rtol=0, atol=1e-15)
