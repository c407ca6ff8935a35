"""The fast matcher's kept terrain screens, its sparse float64 recompute and its single BLAS
thread change no result (issue 13, point 7: transfer speed)."""

import numpy as np
import pytest

from common.terrain import load_terrain
from planner import synthetic
from planner import transfer as T
from planner.features import PCABasis


@pytest.fixture(scope="module")
def basis():
    return PCABasis.load()


@pytest.fixture(scope="module")
def feats(basis):
    src = load_terrain("rocks1,logs1")
    lib = synthetic.standing_library(src, synthetic.random_poses(src, 24, seed=11))
    return [f for f in T.step_features(lib.steps, src, basis) if not isinstance(f, str)]


SPEC = T.CandidateSpec(xy_step=0.02, yaw_step=np.radians(15))


@pytest.mark.parametrize("course", ["rocks2", "rocks1,flat", "flat"])
def test_kept_screen_gives_the_same_matches(course, feats, basis):
    """Cold (screen made), warm (screen kept: only shortlisted windows sampled) and
    best_matches over fast_candidates agree bit for bit on winners and scores."""
    hm = load_terrain(course)
    T.clear_screen_cache()
    cold_st, warm_st = {}, {}
    cold = T.fast_best_matches(feats, hm, basis, SPEC, stats=cold_st, workers=2)
    warm = T.fast_best_matches(feats, hm, basis, SPEC, stats=warm_st, workers=1)
    fast = T.best_matches(feats, T.fast_candidates(hm, basis, SPEC))
    assert cold_st["cached"] == 0 and warm_st["cached"] == warm_st["blocks"] == len(SPEC.yaws())
    assert cold[1] == warm[1] == fast[1]
    assert np.array_equal(cold[0][:, :4], warm[0][:, :4])
    assert np.array_equal(cold[0][:, :4], fast[0][:, :4])
    assert np.allclose(warm[0][:, 4], fast[0][:, 4], rtol=0, atol=1e-15)


def test_screen_is_kept_per_terrain_and_forgotten_when_the_map_changes(feats, basis):
    T.clear_screen_cache()
    hm = load_terrain("rocks2")
    st = {}
    first = T.fast_best_matches(feats, hm, basis, SPEC, stats=st)
    assert st["cached"] == 0
    T.fast_best_matches(feats, hm, basis, SPEC, stats=st)
    assert st["cached"] == st["blocks"]
    # Another map object, even an equal one, is not taken for this one.
    twin = load_terrain("rocks2")
    T.fast_best_matches(feats, twin, basis, SPEC, stats=st)
    assert st["cached"] == 0
    # A map changed in place is not either; the new matches are its own.
    hm.z[:, : hm.z.shape[1] // 2] += 0.01
    changed = T.fast_best_matches(feats, hm, basis, SPEC, stats=st)
    assert st["cached"] == 0
    fresh = T.best_matches(feats, T.fast_candidates(hm, basis, SPEC))
    assert np.array_equal(changed[0][:, :4], fresh[0][:, :4])
    assert not np.array_equal(changed[0][:, 3], first[0][:, 3])
    # At most SCREENS_KEEP screens are kept.
    for course in ("logs1", "steps1", "rocks1"):
        T.fast_best_matches(feats, load_terrain(course), basis, SPEC)
    assert T.kept_screens() == T.SCREENS_KEEP
    T.clear_screen_cache()
    assert T.kept_screens() == 0


def test_transfer_is_the_same_cold_and_warm(basis):
    src = load_terrain("rocks1,logs1")
    target = load_terrain("logs1,rocks1")
    lib = synthetic.standing_library(src, synthetic.random_poses(src, 10, seed=3))
    T.clear_screen_cache()
    cold = T.transfer(lib, src, target, basis, spec=SPEC)
    warm = T.transfer(lib, src, target, basis, spec=SPEC)
    ref = T.transfer(lib, src, target, basis, spec=SPEC, method="reference")
    assert cold.matches == warm.matches
    assert [[(m.x, m.y, m.yaw) for m in p] for p in warm.matches] == \
        [[(m.x, m.y, m.yaw) for m in p] for p in ref.matches]
    assert all(np.array_equal(a.start_feet, b.start_feet) for a, b in zip(cold.library.steps, warm.library.steps))


def test_rows_of_a_padded_product_do_not_depend_on_the_other_rows():
    """What lets a few recomputed windows get fast_candidates' bits (ROW_PAD)."""
    rng = np.random.default_rng(0)
    basis = PCABasis.load()
    n = basis.components.shape[1]
    K = np.ascontiguousarray(np.vstack([basis.components, np.full(n, 1.0 / n)]).T)
    W = rng.normal(0, 0.03, (640, n))
    with T.one_blas_thread():
        full = np.empty((len(W), K.shape[1]))
        T.rows_product(W, K, full)
        # In chunks of 32 rows, as fast_candidates multiplies its windows: the same bits.
        chunked = np.empty_like(full)
        for k in range(0, len(W), 32):
            T.rows_product(W[k:k + 32], K, chunked[k:k + 32])
        assert np.array_equal(chunked, full)
        for _ in range(100):
            u = np.sort(rng.choice(len(W), int(rng.integers(1, 70)), replace=False))
            out = np.empty((len(u), K.shape[1]))
            T.rows_product(W[u], K, out)
            assert np.array_equal(out, full[u])


def test_one_blas_thread_nests_and_restores():
    before = T.blas_thread_counts()
    if not before:
        pytest.skip("no OpenBLAS found in this process")
    ones = [1] * len(before)
    with T.one_blas_thread():
        assert T.blas_thread_counts() == ones
        with T.one_blas_thread():
            assert T.blas_thread_counts() == ones
        assert T.blas_thread_counts() == ones
    assert T.blas_thread_counts() == before
