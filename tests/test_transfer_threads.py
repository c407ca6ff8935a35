"""The fast matcher's threads and its lean sampler change no result (issue 13, point 7)."""

import numpy as np
import pytest

from common.terrain import load_terrain
from planner import synthetic
from planner.features import PCABasis
from planner.transfer import (CandidateSpec, Match, Sampler, best_matches, fast_candidates, reference_candidates,
                              refine, step_features)


@pytest.fixture(scope="module")
def case():
    hm = load_terrain("rocks1,flat")
    basis = PCABasis.load()
    lib = synthetic.standing_library(hm, synthetic.random_poses(hm, 12, seed=7))
    target = hm.cropped(0.3, 0.95, 0.1, 0.5)      # with flat ground: ties must break alike
    feats = [f for f in step_features(lib.steps, hm, basis) if not isinstance(f, str)]
    return target, basis, feats, CandidateSpec(yaw_step=np.radians(15))


def test_best_matches_do_not_depend_on_the_threads(case):
    hm, basis, feats, spec = case
    one = best_matches(feats, fast_candidates(hm, basis, spec, workers=1), workers=1)
    two = best_matches(feats, fast_candidates(hm, basis, spec, workers=2), workers=3)
    ref = best_matches(feats, reference_candidates(hm, basis, spec), workers=2)
    assert one[1] == two[1] == ref[1] > 0
    assert np.array_equal(one[0], two[0])
    # The reference matcher samples differently, equal to a rounding: the same candidates win.
    assert np.array_equal(one[0][:, :3], ref[0][:, :3])
    assert np.allclose(one[0][:, 3:], ref[0][:, 3:], rtol=1e-9, atol=1e-12)


def test_refine_does_not_depend_on_the_threads(case):
    hm, basis, feats, spec = case
    best, _ = best_matches(feats, fast_candidates(hm, basis, spec))
    matches = [(i, Match(*best[i])) for i in range(len(feats)) if np.isfinite(best[i, 3])]
    assert len(matches) >= 8
    one = refine(matches, feats, hm, basis, spec, workers=1)
    three = refine(matches, feats, hm, basis, spec, workers=3)
    assert [(m.x, m.y, m.yaw, m.score, m.mean) for m in one] == [(m.x, m.y, m.yaw, m.score, m.mean) for m in three]


def test_lean_sampler_is_the_sampler_inside_the_map():
    hm = load_terrain("rocks1")
    s = Sampler(hm)
    rng = np.random.default_rng(3)
    fx = rng.uniform(0, s.nx - 1 - 1e-9, 50_000)
    fy = rng.uniform(0, s.ny - 1 - 1e-9, 50_000)
    a, b = np.empty(fx.size), np.empty(fx.size)
    s.at(fx.copy(), fy.copy(), a)
    s.at_inside(fx.copy(), fy.copy(), b)
    assert np.array_equal(a, b)
    # Off the map it gives some value and no error (no valid window uses those points).
    s.at_inside(np.array([-3.0, s.nx + 5.0]), np.array([s.ny + 2.0, -1.0]), b[:2])
    assert np.isfinite(b[:2]).all()
