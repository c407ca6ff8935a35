"""Tests of common.terrain (HeightMap, files, transformations, generators, specs) and its tool."""

import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common import terrain
from common.errors import TerrainError
from common.terrain import HeightMap

SHARED = terrain.find_shared_terrain()
needs_real = pytest.mark.skipif(SHARED is None, reason="shared LittleDog boards not present")


def irregular_axis(rng, n, start=0.0):
    return start + np.concatenate([[0.0], np.cumsum(rng.uniform(0.002, 0.02, n - 1))])


def bump_map(nx=40, ny=30, x0=0.0, y0=0.0, seed=0):
    """A random non-uniform map with distinct heights everywhere (to trace permutations)."""
    rng = np.random.default_rng(seed)
    x = irregular_axis(rng, nx, x0)
    y = irregular_axis(rng, ny, y0)
    return HeightMap(x, y, rng.uniform(0.0, 0.1, (ny, nx)), name="bumps", meta={"seed": seed})


def reference_bilinear(hm, xq, yq):
    from scipy.interpolate import RegularGridInterpolator

    f = RegularGridInterpolator((hm.y, hm.x), hm.z)
    xq = np.clip(xq, hm.x[0], hm.x[-1])
    yq = np.clip(yq, hm.y[0], hm.y[-1])
    return f(np.stack([yq, xq], axis=-1))


# -- interpolation ----------------------------------------------------------------------


@settings(max_examples=60, deadline=None)
@given(
    a=st.floats(-1, 1), b=st.floats(-1, 1), c=st.floats(-1, 1),
    seed=st.integers(0, 2**32 - 1), regular=st.booleans(),
)
def test_bilinear_is_exact_on_planes(a, b, c, seed, regular):
    rng = np.random.default_rng(seed)
    if regular:
        x, y = np.linspace(-0.3, 0.4, 31), np.linspace(0.1, 0.5, 17)
    else:
        x, y = irregular_axis(rng, 31, -0.3), irregular_axis(rng, 17, 0.1)
    hm = HeightMap(x, y, a + b * x[None, :] + c * y[:, None])
    xq = rng.uniform(x[0], x[-1], 200)
    yq = rng.uniform(y[0], y[-1], 200)
    np.testing.assert_allclose(hm.height(xq, yq), a + b * xq + c * yq, rtol=0, atol=1e-12)


@pytest.mark.parametrize("jitter", [0.0, 1e-7, 0.1, 0.3])
def test_height_matches_reference_interpolator(jitter):
    # Up to 0.1 cell the axis takes the direct-index path (1e-7: like float32 board axes),
    # at 0.3 the binary search.
    rng = np.random.default_rng(3)
    x = np.linspace(0, 0.6, 101) + rng.uniform(-jitter, jitter, 101) * 0.006
    y = np.linspace(0, 0.6, 81)
    hm = HeightMap(np.sort(x), y, rng.normal(size=(81, 101)))
    xq, yq = rng.uniform(-0.1, 0.7, (2, 20000))
    xq[:50] = hm.x[:50]  # exactly on samples, where an off-by-one cell would show
    np.testing.assert_allclose(hm.height(xq, yq), reference_bilinear(hm, xq, yq), atol=1e-12)


def test_height_on_samples_broadcast_and_scalar():
    hm = bump_map()
    np.testing.assert_allclose(hm.height(hm.x[None, :], hm.y[:, None]), hm.z, atol=1e-15)
    assert hm.height(hm.x[:3, None], hm.y[None, :5]).shape == (3, 5)
    h = hm.height(hm.x[4], hm.y[7])
    assert np.ndim(h) == 0 and h == pytest.approx(hm.z[7, 4])


def test_outside_queries_clamp_to_the_edge_and_contains_tells_them_apart():
    hm = bump_map()
    xmin, xmax, ymin, ymax = hm.extent
    ys = hm.y[5]
    assert hm.height(xmin - 1.0, ys) == pytest.approx(hm.z[5, 0])
    assert hm.height(xmax + 0.01, ys) == pytest.approx(hm.z[5, -1])
    assert hm.height(xmax + 5, ymax + 5) == pytest.approx(hm.z[-1, -1])
    assert hm.height(xmin - 5, ymin - 5) == pytest.approx(hm.z[0, 0])
    inside = hm.contains([xmin, xmax + 1e-6, 0.5 * (xmin + xmax)], [ymin, ymax, ymin - 1e-6])
    assert inside.tolist() == [True, False, False]


def test_million_queries_are_fast():
    # Gross bound only (about 0.1 s measured on a 2-core machine); benchmarks measure speed.
    hm = terrain.rocks_board(1, resolution=0.0012)
    xq, yq = np.random.default_rng(0).uniform(-0.05, 0.66, (2, 1_000_000))
    hm.height(xq[:1000], yq[:1000])
    t = time.perf_counter()
    hm.height(xq, yq)
    assert time.perf_counter() - t < 1.0


# -- validation and files ------------------------------------------------------------------


@pytest.mark.parametrize(
    "x, y, z, message",
    [
        ([0, 1, 1, 2], [0, 1], np.zeros((2, 4)), "x is not strictly increasing at index 2"),
        ([0, 1], [0, 2, 1], np.zeros((3, 2)), "y is not strictly increasing at index 2"),
        ([0, 1, 2], [0, 1], np.zeros((3, 2)), "z has shape (3, 2)"),
        ([0], [0, 1], np.zeros((2, 1)), "x needs at least 2 samples"),
        ([0, 1], [0, 1], [[0, 1], [np.nan, 0]], "z is not finite at row 1, column 0"),
        ([0, np.inf], [0, 1], np.zeros((2, 2)), "x is not finite at index 1"),
        (np.zeros((2, 2)), [0, 1], np.zeros((2, 2)), "x must be 1-D"),
    ],
)
def test_invalid_maps_are_refused_with_name_and_reason(x, y, z, message):
    with pytest.raises(TerrainError) as err:
        HeightMap(x, y, z, name="foo.npz")
    assert "terrain 'foo.npz'" in str(err.value)
    assert message in str(err.value)


def test_properties():
    hm = HeightMap(np.linspace(1, 2, 11), np.linspace(0, 0.5, 6), np.zeros((6, 11)))
    assert hm.shape == (6, 11)
    assert hm.extent == (1.0, 2.0, 0.0, 0.5)
    assert hm.resolution == pytest.approx((0.1, 0.1))
    assert hm.z.dtype == np.float64


def test_save_load_round_trip(tmp_path):
    hm = bump_map()
    hm.meta["note"] = {"k": [1, 2]}
    path = hm.save(tmp_path / "sub" / "bumps.npz")
    back = HeightMap.load(path)
    np.testing.assert_array_equal(back.x, hm.x)
    np.testing.assert_array_equal(back.y, hm.y)
    np.testing.assert_array_equal(back.z, hm.z)
    assert back.name == "bumps"
    assert back.meta["note"] == {"k": [1, 2]} and back.meta["seed"] == 0
    assert back.meta["source"] == str(path)
    assert list(tmp_path.joinpath("sub").iterdir()) == [path]  # no temporary left behind


def test_float32_save_and_board_layout_files(tmp_path):
    hm = bump_map()
    hm.save(tmp_path / "a.npz", dtype=np.float32)
    back = HeightMap.load(tmp_path / "a.npz")
    assert back.z.dtype == np.float64
    np.testing.assert_array_equal(back.z, hm.z.astype(np.float32))
    # The README layout: bare x, y, z float32 arrays, no name or meta.
    np.savez(tmp_path / "board_Q.npz", x=hm.x.astype(np.float32), y=hm.y.astype(np.float32),
             z=hm.z.astype(np.float32))
    plain = HeightMap.load(tmp_path / "board_Q.npz")
    assert plain.name == "board_Q" and plain.shape == hm.shape


def _write_npz(path, **arrays):
    with open(path, "wb") as f:
        np.savez(f, **arrays)
    return path


@pytest.mark.parametrize(
    "case, message",
    [
        ("nan", "not finite"),
        ("shape", "z has shape"),
        ("decreasing", "not strictly increasing"),
        ("missing", "missing array(s) z"),
        ("truncated", "cannot read"),
        ("garbage", "cannot read"),
        ("meta", "meta is not valid JSON"),
    ],
)
def test_bad_npz_files_raise_terrain_error_naming_the_file(tmp_path, case, message):
    x, y = np.linspace(0, 1, 5), np.linspace(0, 1, 4)
    z = np.zeros((4, 5))
    path = tmp_path / f"bad_{case}.npz"
    if case == "nan":
        z[2, 3] = np.nan
        _write_npz(path, x=x, y=y, z=z)
    elif case == "shape":
        _write_npz(path, x=x, y=y, z=z.T)
    elif case == "decreasing":
        _write_npz(path, x=x[::-1], y=y, z=z)
    elif case == "missing":
        _write_npz(path, x=x, y=y)
    elif case == "truncated":
        HeightMap(x, y, np.random.default_rng(0).normal(size=(4, 5))).save(path)
        data = path.read_bytes()
        path.write_bytes(data[: len(data) // 2])
    elif case == "garbage":
        path.write_bytes(b"not a zip file at all")
    elif case == "meta":
        _write_npz(path, x=x, y=y, z=z, meta=np.array("{oops"))
    with pytest.raises(TerrainError) as err:
        HeightMap.load(path)
    assert str(path) in str(err.value)
    assert message in str(err.value)


def test_unknown_suffix_and_missing_file(tmp_path):
    with pytest.raises(TerrainError, match="unknown file type"):
        HeightMap.load(tmp_path / "a.csv")
    with pytest.raises(TerrainError, match="nothere.npz"):
        HeightMap.load(tmp_path / "nothere.npz")


def test_failed_save_leaves_old_file_and_no_temporary(tmp_path, monkeypatch):
    path = tmp_path / "board.npz"
    old = bump_map(seed=1)
    old.save(path)
    before = path.read_bytes()

    def half_then_fail(f, **arrays):
        f.write(b"PK\x03\x04 half a zip")
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez_compressed", half_then_fail)
    with pytest.raises(OSError, match="disk full"):
        bump_map(seed=2).save(path)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["board.npz"]
    with pytest.raises(TerrainError, match="can only save .npz"):
        old.save(tmp_path / "board.mat")
    bad_meta = HeightMap(old.x, old.y, old.z, name="m", meta={"f": object()})
    with pytest.raises(TerrainError, match="JSON"):
        bad_meta.save(tmp_path / "other.npz")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["board.npz"]


def test_mat_files_load_and_bad_mat_names_the_file(tmp_path):
    import scipy.io

    hm = bump_map()
    # MATLAB stores vectors as 1 x n matrices; meshgrid matrices appear in some files too.
    scipy.io.savemat(tmp_path / "terrainT.mat", {"x": hm.x[None, :], "y": hm.y[:, None], "Z": hm.z})
    back = HeightMap.load(tmp_path / "terrainT.mat")
    np.testing.assert_array_equal(back.z, hm.z)
    np.testing.assert_array_equal(back.x, hm.x)
    X, Y = np.meshgrid(hm.x, hm.y)
    scipy.io.savemat(tmp_path / "mesh.mat", {"x": X, "y": Y, "Z": hm.z})
    np.testing.assert_array_equal(HeightMap.load(tmp_path / "mesh.mat").y, hm.y)
    scipy.io.savemat(tmp_path / "noz.mat", {"x": hm.x, "y": hm.y})
    with pytest.raises(TerrainError, match=r"noz\.mat.*missing variable\(s\) Z"):
        HeightMap.load(tmp_path / "noz.mat")
    (tmp_path / "junk.mat").write_bytes(b"\x00" * 10)
    with pytest.raises(TerrainError, match=r"junk\.mat.*cannot read"):
        HeightMap.load(tmp_path / "junk.mat")


# -- transformations ------------------------------------------------------------------------


def test_four_quarter_turns_are_the_identity():
    hm = bump_map(x0=1.0, y0=-0.2)
    r = hm
    for _ in range(4):
        r = r.rotated90(1)
    np.testing.assert_array_equal(r.z, hm.z)
    np.testing.assert_allclose(r.x, hm.x, atol=1e-12)
    np.testing.assert_allclose(r.y, hm.y, atol=1e-12)
    np.testing.assert_array_equal(hm.rotated90(-1).z, hm.rotated90(3).z)
    np.testing.assert_array_equal(hm.rotated90(1).rotated90(1).z, hm.rotated90(2).z)


@pytest.mark.parametrize("k", [1, 2, 3])
def test_quarter_turn_moves_a_known_point(k):
    # A non-square board away from the origin: 0.5 m along x, 0.3 m along y.
    x = np.linspace(1.0, 1.5, 51)
    y = np.linspace(2.0, 2.3, 31)
    z = np.zeros((31, 51))
    z[24, 10] = 0.05  # a spike at (1.1, 2.24)
    hm = HeightMap(x, y, z)
    r = hm.rotated90(k)
    x0, y0 = 1.0, 2.0
    px, py = 1.1, 2.24
    # Counter-clockwise about the centre, then back to start at (x0, y0).
    expected = {
        1: (x0 + (2.3 - py), y0 + (px - x0)),
        2: (x0 + (1.5 - px), y0 + (2.3 - py)),
        3: (x0 + (py - y0), y0 + (1.5 - px)),
    }[k]
    assert r.x[0] == pytest.approx(x0) and r.y[0] == pytest.approx(y0)
    span = (0.3, 0.5) if k % 2 else (0.5, 0.3)
    assert (r.x[-1] - r.x[0], r.y[-1] - r.y[0]) == pytest.approx(span)
    i, j = np.unravel_index(np.argmax(r.z), r.shape)
    assert (r.x[j], r.y[i]) == pytest.approx(expected)
    assert r.height(*expected) == pytest.approx(0.05)


def test_shift_crop_resample_and_replace():
    hm = bump_map()
    s = hm.shifted(1.0, -2.0, 0.5)
    assert s.height(hm.x[3] + 1.0, hm.y[4] - 2.0) == pytest.approx(hm.z[4, 3] + 0.5)
    assert s.meta["history"][-1]["op"] == "shifted"

    c = hm.cropped(hm.x[5], hm.x[20], hm.y[2], hm.y[9])
    assert c.shape == (8, 16)
    np.testing.assert_array_equal(c.z, hm.z[2:10, 5:21])
    with pytest.raises(TerrainError, match="fewer than 2 samples"):
        hm.cropped(10, 11, 0, 1)

    plane = HeightMap(hm.x, hm.y, 0.1 + 0.2 * hm.x[None, :] - 0.3 * hm.y[:, None])
    r = plane.resampled(0.01)
    assert r.extent == pytest.approx(plane.extent)
    assert np.allclose(np.diff(r.x), np.diff(r.x)[0]) and r.resolution[0] == pytest.approx(0.01, rel=0.05)
    np.testing.assert_allclose(r.z, 0.1 + 0.2 * r.x[None, :] - 0.3 * r.y[:, None], atol=1e-12)

    flat = HeightMap(np.linspace(0, 1, 101), np.linspace(0, 1, 101), np.zeros((101, 101)))
    rocks = HeightMap(np.linspace(5, 6, 11), np.linspace(5, 6, 11), np.full((11, 11), 0.04))
    m = flat.replaced_region(0.2, 0.4, 0.5, 0.7, rocks)
    inside = (flat.x[None, :] >= 0.2) & (flat.x[None, :] <= 0.4) & (flat.y[:, None] >= 0.5) & (flat.y[:, None] <= 0.7)
    assert np.all(m.z[inside] == pytest.approx(0.04)) and np.all(m.z[~inside] == 0)
    assert np.all(flat.z == 0)  # the original is untouched
    # Same world coordinates: a source away from the region gives its clamped edge.
    ramp = HeightMap(np.linspace(0, 1, 11), np.linspace(0, 1, 11), np.tile(np.linspace(0, 1, 11), (11, 1)))
    m2 = flat.replaced_region(0.2, 0.4, 0.5, 0.7, ramp, source_origin=(0.2, 0.5))
    assert m2.height(0.3, 0.6) == pytest.approx(0.3)


# -- composition -------------------------------------------------------------------------------


def test_compose_lays_boards_end_to_end():
    a = HeightMap(np.linspace(0.2, 0.8, 61), np.linspace(0, 0.6, 61), np.full((61, 61), 0.01), name="a")
    b = bump_map(nx=50, ny=20, x0=-3.0, y0=7.0)  # narrower in y, elsewhere in the world
    course = terrain.compose([a, b, a], gap=0.05, resolution=0.002)
    span_b = b.x[-1] - b.x[0]
    total = 0.6 + 0.05 + span_b + 0.05 + 0.6
    assert course.extent[0] == 0.0 and course.extent[1] == pytest.approx(total)
    assert course.extent[2:] == pytest.approx((0.0, 0.6))
    assert [p["x0"] for p in course.meta["parts"]] == pytest.approx([0, 0.65, 0.7 + span_b])
    # On the course's grid, inside each part, the course is that board, placed.
    cols = np.flatnonzero((course.x > 0.66) & (course.x < 0.64 + span_b))
    rows = np.flatnonzero(course.y < b.y[-1] - b.y[0])
    np.testing.assert_allclose(
        course.z[np.ix_(rows, cols)],
        b.height(course.x[cols][None, :] - 0.65 + b.x[0], course.y[rows][:, None] + b.y[0]),
        atol=1e-12,
    )
    # Past the narrow board's y span: its edge height; in the gaps: the floor.
    yb = b.y[-1] - b.y[0]
    assert course.height(0.65 + span_b / 2, 0.55) == pytest.approx(b.height(b.x[0] + span_b / 2, b.y[-1]))
    assert course.height(0.625, 0.3) == 0.0
    assert yb < 0.55
    assert course.height([0.1, total - 0.1], [0.3, 0.3]) == pytest.approx([0.01, 0.01])


def test_compose_rotations_and_default_resolution():
    rng = np.random.default_rng(5)
    # Samples every 1 cm, so they fall on the course's 1 mm grid.
    hm = HeightMap(np.linspace(0, 0.39, 40), np.linspace(0, 0.29, 30), rng.uniform(0, 0.1, (30, 40)))
    fine = HeightMap(np.linspace(0, 0.3, 301), np.linspace(0, 0.3, 301), np.zeros((301, 301)))
    course = terrain.compose([fine, hm], rotations=[0, 90])
    assert course.resolution == pytest.approx((0.001, 0.001), rel=1e-3)
    rot = hm.rotated90(1)
    px, py = rot.x[10], rot.y[20]
    x_in_course = 0.3 + (px - rot.x[0])
    assert course.height(x_in_course, py - rot.y[0]) == pytest.approx(rot.z[20, 10], abs=1e-9)
    with pytest.raises(TerrainError, match="multiple of 90"):
        terrain.compose([hm], rotations=[45])
    with pytest.raises(TerrainError, match="no boards"):
        terrain.compose([])


# -- generators and shipped boards ---------------------------------------------------------------

GENERATORS = [terrain.rocks_board, terrain.logs_board, terrain.steps_board]


@pytest.mark.parametrize("gen", GENERATORS)
def test_generators_are_deterministic_and_realistic(gen):
    a, b, other = gen(seed=7), gen(seed=7), gen(seed=8)
    np.testing.assert_array_equal(a.z, b.z)
    assert not np.array_equal(a.z, other.z)
    assert a.extent == pytest.approx((0, 0.61, 0, 0.61))
    assert a.resolution == pytest.approx((0.0024, 0.0024), rel=0.01)
    assert a.z.min() >= 0
    assert 0.005 < a.z.std() < 0.07  # the real boards: 1-7 cm
    assert a.meta["seed"] == 7 and a.meta["generator"] == gen.__name__


def test_generator_height_ranges():
    rocks = terrain.rocks_board(3)
    assert 0.03 < rocks.z.max() <= 0.06
    logs = terrain.logs_board(3)
    assert 0.02 <= logs.z.max() <= 0.05
    assert np.all(logs.z[:, :12] == 0) and np.all(logs.z[:, -12:] == 0)  # 3 cm free at both ends
    steps = terrain.steps_board(3)
    profile = steps.z[0]
    rises = np.diff(profile)[np.diff(profile) > 0]
    assert np.all((rises >= 0.02) & (rises <= 0.05)) and 3 <= rises.size <= 5
    assert np.all(steps.z == steps.z[:1])  # terraces run straight across
    assert terrain.flat_board().z.max() == 0
    assert terrain.slope_board(0.1).height(0.5, 0.3) == pytest.approx(0.05)
    assert terrain.rocks_board(1, resolution=0.005).shape == (123, 123)


def test_shipped_boards_match_regeneration(tmp_path):
    written = terrain.generate_shipped_boards(tmp_path)
    assert sorted(p.stem for p in written) == terrain.project_board_names()
    for path in written:
        shipped = terrain.BOARDS_DIR / path.name
        assert shipped.stat().st_size < 400_000
        with np.load(shipped) as old, np.load(path) as new:
            for key in ("x", "y"):
                np.testing.assert_array_equal(old[key], new[key])
            # Identical on this machine; 0.1 um slack for another libm's last bit.
            np.testing.assert_allclose(old["z"], new["z"], rtol=0, atol=1e-7)
            assert str(old["name"]) == path.stem


def test_project_board_registry():
    rocks = terrain.project_board("rocks1")
    assert rocks.name == "rocks1" and rocks.meta["generator"] == "rocks_board"
    for name in ("flat", "rocks1", "rocks2", "logs1", "steps1"):
        assert name in terrain.project_board_names()
    with pytest.raises(TerrainError, match="available: flat, .*rocks1"):
        terrain.project_board("rocks99")


# -- specs ----------------------------------------------------------------------------------------


def test_load_terrain_specs(tmp_path, monkeypatch):
    f = terrain.load_terrain("flat")
    assert f.name == "flat"
    path = terrain.project_board("logs1").shifted(2.0, 0).save(tmp_path / "mine.npz")
    mine = terrain.load_terrain(str(path))
    assert mine.extent[0] == pytest.approx(2.0)  # a single board keeps its coordinates
    course = terrain.load_terrain(f" flat, rocks1 @90 ,{path}")
    assert [p["name"] for p in course.meta["parts"]] == ["flat", "rocks1", "logs1"]
    assert [p["rotation"] for p in course.meta["parts"]] == [0, 90, 0]
    assert course.extent[1] == pytest.approx(3 * 0.61)
    rocks_rot = terrain.project_board("rocks1").rotated90(1)
    assert course.height(0.61 + 0.2, 0.3) == pytest.approx(rocks_rot.height(0.2, 0.3), abs=1e-9)
    assert terrain.load_terrain("rocks1@-90").z.tolist() == rocks_rot.rotated90(2).z.tolist()
    with pytest.raises(TerrainError, match="multiple of 90"):
        terrain.load_terrain("flat@45")
    with pytest.raises(TerrainError, match="empty board name"):
        terrain.load_terrain("flat,,rocks1")
    monkeypatch.delenv("TRAJLIB_TERRAIN_DIR", raising=False)
    with pytest.raises(TerrainError, match="no terrain directory"):
        terrain.load_terrain("real:B")


def test_default_terrain_dir_follows_environment(monkeypatch, tmp_path):
    monkeypatch.delenv("TRAJLIB_TERRAIN_DIR", raising=False)
    assert terrain.default_terrain_dir() is None
    monkeypatch.setenv("TRAJLIB_TERRAIN_DIR", str(tmp_path))
    assert terrain.default_terrain_dir() == tmp_path
    bump_map().save(tmp_path / "board_T.npz")
    assert terrain.load_terrain("real:T").name == "real:T"
    with pytest.raises(TerrainError, match="available: T"):
        terrain.real_board("B")


@needs_real
def test_real_boards_b_and_c():
    b = terrain.real_board("B", SHARED)
    c = terrain.real_board("C", SHARED)
    assert b.shape == c.shape == (513, 513)
    assert b.resolution == pytest.approx((0.00119, 0.00119), rel=0.01)
    assert b.z.std() == pytest.approx(0.020, abs=0.001)  # the README's table
    assert c.z.std() == pytest.approx(0.016, abs=0.001)
    course = terrain.load_terrain("real:B,real:C@90", terrain_dir=SHARED)
    assert course.extent[1] == pytest.approx(b.extent[1] - b.extent[0] + c.extent[3] - c.extent[2], abs=1e-6)
    with pytest.raises(TerrainError, match=r"available: .*\bB\b.*\bC\b"):
        terrain.real_board("NOPE", SHARED)


@needs_real
def test_real_board_mat_round_trip(tmp_path):
    import scipy.io

    c = terrain.real_board("C", SHARED)
    scipy.io.savemat(tmp_path / "terrainC.mat", {"x": c.x, "y": c.y, "Z": c.z})
    back = HeightMap.load(tmp_path / "terrainC.mat")
    np.testing.assert_array_equal(back.x, c.x)
    np.testing.assert_array_equal(back.z, c.z)
    assert terrain.load_terrain(str(tmp_path / "terrainC.mat")).shape == (513, 513)


# -- the tool -------------------------------------------------------------------------------------


def test_tool_info_compose_plot_and_errors(tmp_path, capsys):
    from tools.terrain_tool import main

    assert main(["info", "flat,rocks1"]) == 0
    out = capsys.readouterr().out
    assert "1.2200 m" in out and "part:        rocks1" in out
    assert main(["compose", "flat,steps1@180", "--out", str(tmp_path / "c.npz"), "--resolution", "0.005"]) == 0
    c = HeightMap.load(tmp_path / "c.npz")
    assert c.extent[1] == pytest.approx(1.22) and c.resolution[0] == pytest.approx(0.005, rel=0.01)
    assert main(["plot", "logs1", "--out", str(tmp_path / "logs.png"), "--dpi", "40"]) == 0
    assert (tmp_path / "logs.png").read_bytes()[:4] == b"\x89PNG"
    capsys.readouterr()
    assert main(["info", "nosuchboard"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unknown project board 'nosuchboard'" in err
    assert main(["generate", str(tmp_path / "boards")]) == 0
    assert (tmp_path / "boards" / "rocks2.npz").is_file()
