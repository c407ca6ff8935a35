"""The fast matcher's float32 screening (fast_best_matches) changes no result (issue 13, point 7)."""

import numpy as np
import pytest

from common.terrain import load_terrain
from planner import synthetic
from planner import transfer as T
from planner.features import PCABasis


@pytest.fixture(scope="module")
def feats():
    src = load_terrain("rocks1,logs1")
    lib = synthetic.standing_library(src, synthetic.random_poses(src, 24, seed=11))
    return [f for f in T.step_features(lib.steps, src, PCABasis.load()) if not isinstance(f, str)]


def _terrain(course, maybe_shared_terrain):
    if course.startswith("real:") and maybe_shared_terrain is None:
        pytest.skip("no shared LittleDog terrain")
    return load_terrain(course, str(maybe_shared_terrain) if maybe_shared_terrain else None)


@pytest.mark.parametrize("course", ["flat", "rocks1,flat", "logs1", "rocks2", "real:A", "real:B"])
def test_screened_matches_are_the_fast_and_reference_ones(course, feats, maybe_shared_terrain):
    """best_matches over fast_candidates (winners, scores), the reference's winners; flat
    ground (ties) goes to the float64 fallback, rough ground is screened."""
    hm = _terrain(course, maybe_shared_terrain)
    basis = PCABasis.load()
    spec = T.CandidateSpec(xy_step=0.02, yaw_step=np.radians(15))
    st = {}
    new = T.fast_best_matches(feats, hm, basis, spec, stats=st, workers=2)
    fast = T.best_matches(feats, T.fast_candidates(hm, basis, spec))
    ref = T.best_matches(feats, T.reference_candidates(hm, basis, spec))
    assert new[1] == fast[1] == ref[1] > 0
    # Same winners and scores; a window mean recomputed in a smaller product may round
    # differently (seen: 2e-18 m).
    assert np.array_equal(new[0][:, :4], fast[0][:, :4])
    assert np.allclose(new[0][:, 4], fast[0][:, 4], rtol=0, atol=1e-15)
    assert np.array_equal(new[0][:, :3], ref[0][:, :3])
    assert np.allclose(new[0][:, 3:], ref[0][:, 3:], rtol=1e-9, atol=1e-12)
    assert st["blocks"] == st["screened"] + st["fallback"] == len(spec.yaws())
    if course == "flat":
        assert st["fallback"] == st["blocks"]
    elif course != "rocks1,flat":
        assert st["screened"] == st["blocks"] and st["recomputed"] < 0.2 * st["candidates"]


@pytest.mark.parametrize("course", ["flat", "logs1", "rocks1,flat", "real:C", "real:D"])
def test_float32_distances_are_well_inside_the_bound(course, feats, maybe_shared_terrain):
    """|D32 - D| over every candidate of several yaws stays below 1/20 of the screening bound
    (D32 from the screen's own float32 projections, D from fast_candidates' float64 ones)."""
    hm = _terrain(course, maybe_shared_terrain)
    basis = PCABasis.load()
    grid, spec = basis.grid, T.CandidateSpec()
    n = grid.size
    S = np.array([f.proj for f in feats])
    S_2, S2 = -2.0 * S, np.einsum("ij,ij->i", S, S)
    screen = T.TerrainScreen(hm, basis, spec)
    for yaw in spec.yaws()[::4]:
        a, b, x, y = T.lattice(hm, spec, yaw, grid)
        blk, made = screen.block(yaw)
        assert made and np.array_equal(blk.x, x) and np.array_equal(blk.y, y)
        D32 = blk.P32 @ S_2.T.astype(np.float32) + blk.p2[:, None]
        P = screen.full(blk).proj            # float64, as fast_candidates has it
        D = P @ S_2.T + np.einsum("ij,ij->i", P, P)[:, None]
        scale = (np.sqrt(S2) + np.sqrt(blk.p2.max() * (1 + 1e-3))) ** 2 + n * screen.zr ** 2
        assert np.all(np.abs(D32 - D) <= T.SCREEN_REL * scale / 20)


def test_transfer_uses_the_screen_and_gives_the_reference_library(maybe_shared_terrain):
    hm = load_terrain("rocks1,logs1")
    target = load_terrain("logs1,rocks1")
    lib = synthetic.standing_library(hm, synthetic.random_poses(hm, 10, seed=3))
    spec = T.CandidateSpec(xy_step=0.02, yaw_step=np.radians(15))
    fast = T.transfer(lib, hm, target, spec=spec)
    ref = T.transfer(lib, hm, target, spec=spec, method="reference")
    assert [[(m.x, m.y, m.yaw) for m in p] for p in fast.matches] == \
        [[(m.x, m.y, m.yaw) for m in p] for p in ref.matches]
    assert sum(1 for p in fast.matches if p) >= 5


def _along_ones(basis):
    """The shipped basis with its first component turned partly along the all-ones vector."""
    C = basis.components.copy()
    n = C.shape[1]
    C[0] = (C[0] + 0.3 / np.sqrt(n)) / np.linalg.norm(C[0] + 0.3 / np.sqrt(n))
    return PCABasis(C, basis.mean, basis.explained_variance, basis.total_variance, basis.grid, basis.provenance)


@pytest.mark.parametrize("along_ones", [False, True])
def test_screen_with_and_without_the_mean_kernel(along_ones, feats):
    """The float32 screen leaves out the window-mean kernel only for a basis orthogonal to
    ones (the shipped one); with a component along ones it keeps it. Either way the
    distances stay well inside the bound and the matches are fast_candidates' ones."""
    hm = load_terrain("rocks2")
    basis = PCABasis.load()
    if along_ones:
        basis = _along_ones(basis)
        src = load_terrain("rocks1,logs1")
        lib = synthetic.standing_library(src, synthetic.random_poses(src, 24, seed=11))
        feats = [f for f in T.step_features(lib.steps, src, basis) if not isinstance(f, str)]
    spec = T.CandidateSpec(xy_step=0.02, yaw_step=np.radians(15))
    screen = T.TerrainScreen(hm, basis, spec)
    assert screen.k32.shape[1] == basis.k + (1 if along_ones else 0)
    n = basis.grid.size
    S = np.array([f.proj for f in feats])
    S_2, S2 = -2.0 * S, np.einsum("ij,ij->i", S, S)
    for yaw in spec.yaws()[::2]:
        blk, _ = screen.block(yaw)
        assert blk.P32.shape[1] == basis.k
        P = screen.full(blk).proj
        D32 = blk.P32 @ S_2.T.astype(np.float32) + blk.p2[:, None]
        D = P @ S_2.T + np.einsum("ij,ij->i", P, P)[:, None]
        scale = (np.sqrt(S2) + np.sqrt(blk.p2.max() * (1 + 1e-3))) ** 2 + n * screen.zr ** 2
        assert np.all(np.abs(D32 - D) <= T.SCREEN_REL * scale / 20)
    T.clear_screen_cache()
    new = T.fast_best_matches(feats, hm, basis, spec, workers=2)
    fast = T.best_matches(feats, T.fast_candidates(hm, basis, spec))
    assert new[1] == fast[1] > 0
    assert np.array_equal(new[0][:, :4], fast[0][:, :4])
