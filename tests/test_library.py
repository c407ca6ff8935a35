"""Step library: file round trip, PLAN message round trip, bad files."""

import dataclasses
import json

import numpy as np
import pytest

from common.errors import LibraryError
from common.frames import Pose, quat_from_rpy
from common.kinematics import feet_world
from common.library import Library, Step
from common.model import standing_pose


def make_step(rng, n=40, origin="recorded", **kw):
    body = Pose(np.array([rng.uniform(0, 1), rng.uniform(0, 0.5), 0.145]), quat_from_rpy(0, 0, rng.uniform(-0.3, 0.3)))
    q0 = standing_pose() + rng.normal(0, 0.02, 12)
    t = np.arange(n) / 100.0
    q = q0 + np.outer(np.sin(np.linspace(0, np.pi, n)), rng.normal(0, 0.1, 12))
    stance = np.ones((n, 4), bool)
    stance[5:n - 5, rng.integers(4)] = False
    pos = body.pos + np.outer(t, [0.04, 0, 0])
    return Step(feet_world(q0, body), body.pos, body.quat, q0, t, q, pos, np.tile(body.quat, (n, 1)),
                stance, origin=origin, **kw)


@pytest.fixture
def library():
    rng = np.random.default_rng(0)
    steps = [make_step(rng, n=30 + 5 * i) for i in range(5)]
    steps.append(make_step(rng, origin="transferred", source_library="lib_B", source_step=3, match_score=0.12))
    steps.append(make_step(rng, n=0, origin="planned", end_feet=np.full((4, 3), 0.2),
                           planned_body=[0.2, 0.2, 0.14, 0.1]))
    steps.append(make_step(rng, origin="synthetic"))
    return Library(steps, name="test", terrain="real:B", source="unit test", meta={"k": [1, 2]})


def assert_same(a: Library, b: Library):
    assert (a.name, a.terrain, a.source, a.meta) == (b.name, b.terrain, b.source, b.meta)
    assert len(a) == len(b)
    for s, t in zip(a, b):
        for f in ("start_feet", "start_body_pos", "start_body_quat", "start_q", "t", "q", "body_pos",
                  "body_quat", "stance"):
            np.testing.assert_array_equal(getattr(s, f), getattr(t, f), err_msg=f)
        assert (s.origin, s.source_library, s.source_step, s.match_score) == \
            (t.origin, t.source_library, t.source_step, t.match_score)


def test_file_roundtrip(tmp_path, library):
    path = library.save(tmp_path / "lib.npz")
    assert_same(library, Library.load(path))
    assert [p.name for p in tmp_path.iterdir()] == ["lib.npz"]     # no temporary left over


def test_lcm_roundtrip(library):
    from lcmtypes import library_t
    msg = library_t.decode(library.to_lcm(utime=5).encode())
    assert msg.utime == 5 and msg.nsteps == len(library)
    assert_same(library, Library.from_lcm(msg))


def test_truncated_file_is_an_error_naming_it(tmp_path, library):
    path = library.save(tmp_path / "lib.npz")
    data = path.read_bytes()
    bad = tmp_path / "cut.npz"
    bad.write_bytes(data[: len(data) // 2])
    with pytest.raises(LibraryError, match="cut.npz"):
        Library.load(bad)


def test_other_version_is_an_error(tmp_path, library):
    path = library.save(tmp_path / "lib.npz")
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    header = json.loads(str(arrays["header"]))
    header["version"] = 99
    arrays["header"] = np.array(json.dumps(header))
    np.savez(tmp_path / "v99.npz", **arrays)
    with pytest.raises(LibraryError, match="version 99"):
        Library.load(tmp_path / "v99.npz")


def test_inconsistent_offsets_are_an_error(tmp_path, library):
    path = library.save(tmp_path / "lib.npz")
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["offsets"] = arrays["offsets"][:-1]
    np.savez(tmp_path / "off.npz", **arrays)
    with pytest.raises(LibraryError, match="offsets"):
        Library.load(tmp_path / "off.npz")


def test_failed_save_keeps_old_file(tmp_path, library):
    path = library.save(tmp_path / "lib.npz")
    before = path.read_bytes()
    library.steps[0].q[0, 0] = np.nan     # bypasses validation: the writer must not care
    library.steps.append("not a step")
    with pytest.raises(Exception):
        library.save(path)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["lib.npz"]


def test_step_validation():
    rng = np.random.default_rng(1)
    s = make_step(rng)
    with pytest.raises(LibraryError, match="origin"):
        Step(s.start_feet, s.start_body_pos, s.start_body_quat, s.start_q, s.t, s.q, s.body_pos,
             s.body_quat, s.stance, origin="dreamed")
    q = s.q.copy()
    q[3, 3] = np.inf
    with pytest.raises(LibraryError, match="q"):
        Step(s.start_feet, s.start_body_pos, s.start_body_quat, s.start_q, s.t, q, s.body_pos,
             s.body_quat, s.stance)


def test_synthetic_steps_have_their_own_origin_and_old_files_still_load(tmp_path):
    from common.terrain import project_board
    from planner.synthetic import standing_library

    board = project_board("flat")
    lib = standing_library(board, [(0.3, 0.3, 0.0), (0.32, 0.3, 0.1)])
    assert len(lib) == 2 and {s.origin for s in lib} == {"synthetic"}
    # Libraries written before the origin existed said "recorded" for the same steps.
    old = Library([dataclasses.replace(s, origin="recorded") for s in lib], lib.name, lib.terrain,
                  lib.source, lib.meta)
    loaded = Library.load(old.save(tmp_path / "old.npz"))
    assert [s.origin for s in loaded] == ["recorded", "recorded"]
    assert_same(old, loaded)


def test_transformed_moves_feet_and_body_rigidly():
    rng = np.random.default_rng(2)
    s = make_step(rng)
    T = Pose(np.array([0.5, -0.2, 0.03]), quat_from_rpy(0, 0, 0.4))
    m = s.transformed(T, origin="transferred", source_step=0)
    np.testing.assert_allclose(m.start_feet, T.apply(s.start_feet))
    np.testing.assert_allclose(m.final_feet(), T.apply(s.final_feet()), atol=1e-12)
    np.testing.assert_array_equal(m.q, s.q)
    assert m.origin == "transferred" and s.origin == "recorded"
    assert s.swing_legs() and len(s.swing_legs()) == 1


def test_saved_files_are_readable_and_keep_long_names(tmp_path, library):
    import os
    umask = os.umask(0o022)
    try:
        library.steps[0].source_library = "L" * 600          # longer than any fixed-width field
        path = library.save(tmp_path / "lib.npz")
        assert path.stat().st_mode & 0o777 == 0o644          # not mkstemp's 0600
        os.chmod(path, 0o640)
        library.save(path)                                    # rewriting keeps the file's mode
        assert path.stat().st_mode & 0o777 == 0o640
    finally:
        os.umask(umask)
    assert Library.load(path).steps[0].source_library == "L" * 600


def test_planned_steps_keep_footholds_body_and_the_plan_goal(tmp_path):
    """A planned step (n = 0) carries its footholds and hypothetical body placement through
    the file, the PLAN message and a rigid motion; the plan's id and goal travel too."""
    from common.frames import Pose, quat_from_rpy
    feet = np.array([[0.38, 0.385, 0.01], [0.38, 0.215, 0.01], [0.22, 0.385, 0.01], [0.22, 0.215, 0.01]])
    end = feet.copy()
    end[3, 0] += 0.1
    empty = dict(t=np.zeros(0), q=np.zeros((0, 12)), body_pos=np.zeros((0, 3)),
                 body_quat=np.zeros((0, 4)), stance=np.zeros((0, 4), bool))
    st = Step(feet, [0.3, 0.3, 0.135], [1, 0, 0, 0], standing_pose(), **empty, origin="planned",
              end_feet=end, planned_body=[0.31, 0.3, 0.135, 0.0])
    lib = Library([st], name="plan", plan_id=42, goal=np.array([1.0, 0.3, 0.0]), goal_tolerance=0.05)
    for back in (Library.load(lib.save(tmp_path / "p.npz")), Library.from_lcm(lib.to_lcm())):
        s = back.steps[0]
        assert s.n == 0 and s.origin == "planned"
        assert np.allclose(s.final_feet(), end) and np.allclose(s.planned_body, [0.31, 0.3, 0.135, 0.0])
        assert back.plan_id == 42 and np.allclose(back.goal, [1.0, 0.3, 0.0]) and back.goal_tolerance == 0.05
    T = Pose(np.array([1.0, 2.0, 0.0]), quat_from_rpy(0.0, 0.0, np.pi / 2))
    moved = st.transformed(T)
    assert np.allclose(moved.final_feet(), T.apply(end))
    assert np.allclose(moved.planned_body, [*T.apply([0.31, 0.3, 0.135]), np.pi / 2])
    with pytest.raises(LibraryError, match="footholds"):
        Step(feet, [0.3, 0.3, 0.135], [1, 0, 0, 0], standing_pose(), **empty, origin="planned")


def _v2_library(tmp_path):
    from common.terrain import project_board
    from planner.features import attach_features
    from planner.synthetic import standing_library
    board = project_board("rocks1")
    lib = standing_library(board, [(0.3, 0.3, 0.0), (0.32, 0.28, 0.1), (0.05, 0.3, 0.0)])
    n = attach_features(lib, board)
    return board, lib, n


def test_version_2_stores_each_steps_height_feature_with_its_grid_and_basis(tmp_path):
    from planner.features import GRID
    board, lib, n = _v2_library(tmp_path)
    assert n == 2 and lib[2].feature is None           # its window leaves the board at x = 0.05
    loaded = Library.load(lib.save(tmp_path / "v2.npz"))
    assert_same(lib, loaded)
    for a, b in zip(lib, loaded):
        assert (a.feature is None) == (b.feature is None)
        if a.feature is not None:
            np.testing.assert_array_equal(a.feature, b.feature)
            assert a.feature.shape == (GRID.size,) and abs(a.feature.mean()) < 1e-12
            assert b.feature_mean == a.feature_mean
    info = loaded.feature_info
    assert info["grid"] == GRID.as_dict() and info["basis"]["path"].endswith("basis.npz")
    assert info["basis"]["sha256"] and info["terrain"] == "rocks1"
    with np.load(tmp_path / "v2.npz") as z:
        assert json.loads(str(z["header"]))["version"] == 2
    # A moved step describes other terrain: it keeps no feature.
    assert lib[0].transformed(Pose(np.array([0.1, 0, 0]), quat_from_rpy(0, 0, 0))).feature is None


def test_version_1_files_still_load(tmp_path, library):
    path = library.save(tmp_path / "lib.npz")
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files if k not in ("feature", "feature_mean")}
    header = json.loads(str(arrays["header"]))
    header["version"] = 1
    header.pop("feature")
    arrays["header"] = np.array(json.dumps(header))
    np.savez(tmp_path / "v1.npz", **arrays)
    loaded = Library.load(tmp_path / "v1.npz")
    assert_same(library, loaded)
    assert loaded.feature_info is None and all(s.feature is None for s in loaded)


def test_features_that_disagree_with_the_header_are_an_error(tmp_path):
    board, lib, _ = _v2_library(tmp_path)
    path = lib.save(tmp_path / "v2.npz")
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["feature"] = arrays["feature"][:, :100]
    np.savez(tmp_path / "bad.npz", **arrays)
    with pytest.raises(LibraryError, match="feature grid"):
        Library.load(tmp_path / "bad.npz")
    lib.feature_info = None
    with pytest.raises(LibraryError, match="feature_info"):
        lib.save(tmp_path / "none.npz")
