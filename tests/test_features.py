"""Local frames, feature vectors and the PCA basis (planner/features.py)."""

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common.terrain import HeightMap, project_board
from common.errors import FrameError
from common.frames import LocalFrame, stance_frame
from planner.features import (DEFAULT_BASIS, GRID, FeatureGrid, PCABasis, PlannerError,
                              build_basis, feature_vector, window_inside, window_points)


def test_grid_is_the_papers():
    assert (GRID.nx, GRID.ny, GRID.size) == (29, 16, 464)
    assert GRID.u[0] == pytest.approx(-0.168) and GRID.u[-1] == pytest.approx(0.168)
    assert GRID.v[0] == pytest.approx(-0.090) and GRID.v[-1] == pytest.approx(0.090)
    assert np.allclose(np.diff(GRID.u), 0.012) and np.allclose(np.diff(GRID.v), 0.012)


@settings(max_examples=50, deadline=None)
@given(x=st.floats(-1, 1), y=st.floats(-1, 1), z=st.floats(-0.1, 0.3), yaw=st.floats(-3.1, 3.1))
def test_local_frame_follows_a_rigid_motion(x, y, z, yaw):
    feet = np.array([[0.07, 0.08, 0.0], [0.07, -0.08, 0.01], [-0.07, 0.08, 0.02], [-0.07, -0.08, 0.0]])
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    moved = feet @ R.T + [x, y, z]
    fr = stance_frame(moved)
    assert np.allclose([fr.x, fr.y, fr.z], moved.mean(axis=0))
    assert np.isclose(np.angle(np.exp(1j * (fr.yaw - yaw))), 0.0, atol=1e-9)


def test_local_frame_needs_an_x_axis():
    with pytest.raises(FrameError, match="no x axis"):
        stance_frame(np.zeros((4, 3)))


def test_feature_is_zero_mean_and_samples_in_the_frame():
    x = np.linspace(0, 1, 201)
    y = np.linspace(0, 1, 201)
    hm = HeightMap(x, y, 0.3 * x[None, :] + 0.0 * y[:, None], name="ramp")
    fr = LocalFrame(0.5, 0.5, 0.0, 0.0)
    f = feature_vector(hm, fr)
    assert f.shape == (464,) and abs(f.mean()) < 1e-15
    # Rows follow the local y, columns the local x: the ramp rises along each row.
    assert np.allclose(f.reshape(16, 29)[0], 0.3 * GRID.u)
    # Turned by 90 degrees, the dog looks along +y, where this ramp is level.
    f90 = feature_vector(hm, LocalFrame(0.5, 0.5, 0.0, np.pi / 2))
    assert np.allclose(f90.reshape(16, 29)[:, 0], -0.3 * GRID.v)
    X, Y = window_points(0.5, 0.5, np.pi / 2)
    assert np.allclose(X[:, 0], 0.5 - GRID.v) and np.allclose(Y[0], 0.5 + GRID.u)


def test_window_inside():
    hm = project_board("flat")
    hx, hy = GRID.half_extent
    assert window_inside(hm, hx, hy, 0.0)
    assert not window_inside(hm, hx - 1e-4, 0.3, 0.0)
    assert not window_inside(hm, hx, 0.3, 0.1)      # turned, a corner pokes out


@pytest.fixture(scope="module")
def small_basis():
    return build_basis([project_board("rocks1"), project_board("logs1")], stride=0.03)


def test_basis_is_orthonormal_and_orthogonal_to_ones(small_basis):
    C = small_basis.components
    assert C.shape == (32, 464)
    assert np.allclose(C @ C.T, np.eye(32), atol=1e-10)
    assert np.abs(C.sum(axis=1)).max() < 1e-12
    assert 0 < small_basis.explained_fraction <= 1
    assert small_basis.provenance["boards"][0]["name"] == "rocks1"


def test_basis_variance_option():
    b = build_basis([project_board("rocks1")], n_components=None, variance=0.95, stride=0.03)
    assert b.explained_fraction >= 0.95 and b.k < 464
    fewer = build_basis([project_board("rocks1")], n_components=None, variance=0.5, stride=0.03)
    assert fewer.k < b.k


def test_basis_round_trip_keeps_provenance(small_basis, tmp_path):
    path = small_basis.save(tmp_path / "b.npz")
    b = PCABasis.load(path)
    assert np.array_equal(b.components, small_basis.components)
    assert b.provenance["boards"] == small_basis.provenance["boards"]
    assert b.provenance["path"] == str(path)


def test_basis_of_another_grid_is_refused(tmp_path):
    other = FeatureGrid(nx=21, ny=11, spacing=0.015)
    b = build_basis([project_board("rocks1")], n_components=8, stride=0.05, grid=other)
    path = b.save(tmp_path / "other.npz")
    with pytest.raises(PlannerError, match="21 x 11 grid"):
        PCABasis.load(path)


def test_not_a_basis_is_refused(tmp_path):
    bad = tmp_path / "bad.npz"
    np.savez(bad, header=np.array(json.dumps({"format": "something-else", "version": 1})))
    with pytest.raises(PlannerError, match="format"):
        PCABasis.load(bad)
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip")
    with pytest.raises(PlannerError, match="not a readable PCA basis"):
        PCABasis.load(junk)
    with pytest.raises(PlannerError, match="not found"):
        PCABasis.load(tmp_path / "missing.npz")


def test_shipped_basis_comes_from_the_project_boards():
    b = PCABasis.load(DEFAULT_BASIS)
    assert b.k == 32
    names = {d["name"] for d in b.provenance["boards"]}
    assert {"rocks1", "rocks2", "logs1", "steps1"} <= names
    assert all(d["source"].startswith("data/boards/") for d in b.provenance["boards"])
