"""Library transfer (planner/transfer.py): matching, the two matchers, acceptance on boards.

The acceptance cases run on the project's own boards always and on the real LittleDog
boards when ../shared/terrain is there (the shared_terrain fixture skips otherwise).
"""

import json

import numpy as np
import pytest

from common.errors import LibraryError
from common.library import Library
from common.terrain import load_terrain, project_board, real_board
from planner.__main__ import main as planner_main
from common.frames import stance_frame
from planner.features import GRID, PCABasis, PlannerError, raw_window
from planner import synthetic
from planner.transfer import (CandidateSpec, Progress, fast_candidates, lattice, reference_candidates,
                              transfer, transfer_library)

POS_TOL = 0.01
YAW_TOL = np.radians(2.0)


@pytest.fixture(scope="module")
def basis():
    return PCABasis.load()


def with_relief(hm, poses, min_std=0.004):
    """Poses whose window is not (nearly) flat: on flat ground every pose looks the same."""
    return [p for p in poses if np.std(raw_window(hm, *p)) >= min_std]


def frames(lib):
    return [stance_frame(s.start_feet) for s in lib.steps]


def angle_diff(a, b):
    return abs(np.angle(np.exp(1j * (a - b))))


def assert_back_home(lib, res, expected=None):
    """Every step matched, within 1 cm and 2 degrees of its expected frame (default: its own)."""
    expected = expected or frames(lib)
    for k, (fr, entry) in enumerate(zip(expected, res.report["steps"])):
        assert entry["matched"], (k, entry)
        assert np.hypot(entry["x"] - fr.x, entry["y"] - fr.y) < POS_TOL, (k, entry, fr)
        assert angle_diff(entry["yaw"], fr.yaw) < YAW_TOL, (k, entry, fr)


# ---------------------------------------------------------------- the two matchers


def test_candidates_are_on_the_map_and_within_the_yaw_limit():
    hm = project_board("rocks1")
    spec = CandidateSpec()
    yaws = spec.yaws()
    assert len(yaws) == 19 and yaws[0] == pytest.approx(-np.pi / 4) and yaws[-1] == pytest.approx(np.pi / 4)
    for yaw in (yaws[0], 0.0, yaws[-1]):
        a, b, x, y = lattice(hm, spec, yaw, GRID)
        assert len(a) > 0
        from planner.features import window_points
        X, Y = window_points(x, y, yaw)
        assert hm.contains(X, Y).all()


@pytest.mark.parametrize("step,orthogonal", [(0.01, True), (0.01, False), (0.007, True), (0.012, True), (0.012, False)])
def test_fast_gives_the_reference_projections(basis, step, orthogonal):
    """Same candidates, projections equal to 1e-9 relative, for any basis and step."""
    hm = project_board("rocks2").cropped(0.05, 0.55, 0.05, 0.5)
    b = basis
    if not orthogonal:      # a basis with a component along ones: the mean must still cancel
        C = b.components.copy()
        C[0] = (C[0] + 0.3 / np.sqrt(464)) / np.linalg.norm(C[0] + 0.3 / np.sqrt(464))
        b = PCABasis(C, b.mean, b.explained_variance, b.total_variance, b.grid, b.provenance)
    spec = CandidateSpec(xy_step=step, yaw_step=np.radians(15))
    ref, fast = list(reference_candidates(hm, b, spec)), list(fast_candidates(hm, b, spec, workers=2))
    assert len(ref) == len(fast) == len(spec.yaws())
    for r, f in zip(ref, fast):
        assert np.array_equal(r.a, f.a) and np.array_equal(r.b, f.b)
        if len(r):
            scale = np.abs(r.proj).max()
            assert np.abs(r.proj - f.proj).max() <= 1e-9 * scale
            assert np.abs(r.mean - f.mean).max() <= 1e-12
    assert sum(len(r) for r in ref) > 500


def test_fast_and_reference_give_identical_matches(basis):
    hm = load_terrain("rocks1,flat")
    lib = synthetic.standing_library(hm, synthetic.random_poses(hm, 10, seed=4))
    target = hm.cropped(0.3, 0.95, 0.1, 0.5)         # with flat ground: ties must break alike
    spec = CandidateSpec(yaw_step=np.radians(15))
    r = transfer(lib, hm, target, basis, spec=spec, method="reference", refine_matches=False)
    f = transfer(lib, hm, target, basis, spec=spec, method="fast", refine_matches=False)
    for a, b in zip(r.report["steps"], f.report["steps"]):
        assert (a["matched"], a["x"], a["y"], a["yaw"]) == (b["matched"], b["x"], b["y"], b["yaw"])
        assert a["score"] == pytest.approx(b["score"], rel=1e-9, abs=1e-12)


# ---------------------------------------------------------------- acceptance


def _same_terrain(hm, basis, n, seed, relief=True):
    poses = synthetic.random_poses(hm, 3 * n, seed=seed)
    poses = (with_relief(hm, poses) if relief else poses)[:n]
    lib = synthetic.standing_library(hm, poses)
    assert len(lib) >= n // 2
    res = transfer(lib, hm, hm, basis)
    assert_back_home(lib, res)
    # The transferred step is the source step moved by (almost) nothing.
    for src, new in zip(lib.steps, res.library.steps):
        assert new.origin == "transferred" and new.match_score == pytest.approx(res.report["steps"][new.source_step]["score"])
        assert np.abs(new.start_feet - src.start_feet).max() < POS_TOL + 0.01
    return lib, res


# Not logs1 or steps1: a log or a terrace looks the same all along itself, so there a step
# rightly matches anywhere along it, not only at home.
@pytest.mark.parametrize("board", ["rocks1", "rocks2"])
def test_same_terrain_project_boards(basis, board):
    _same_terrain(project_board(board), basis, 8, seed=1)


@pytest.mark.parametrize("board", ["B", "C", "D", "W", "AC"])
def test_same_terrain_real_boards(basis, shared_terrain, board):
    _same_terrain(real_board(board, shared_terrain), basis, 8, seed=2, relief=False)


def _moved(hm, basis, dx, dy, angle, seed):
    lib = synthetic.standing_library(hm, with_relief(hm, synthetic.random_poses(hm, 30, seed=seed))[:8])
    moved, M = synthetic.moved_terrain(hm, dx, dy, angle)
    expected = []
    for fr in frames(lib):
        p = M.apply(np.array([fr.x, fr.y, fr.z]))
        expected.append(type(fr)(p[0], p[1], p[2], fr.yaw + angle))
    res = transfer(lib, hm, moved, basis)
    assert_back_home(lib, res, expected)
    # The whole step moved with the terrain: its feet are where the moved feet are.
    for src, new in zip(lib.steps, res.library.steps):
        assert np.abs(new.start_feet - M.apply(src.start_feet)).max() < 0.015


def test_shifted_and_rotated_project_board(basis):
    _moved(project_board("rocks1"), basis, 0.13, -0.05, 0.35, seed=5)


def test_shifted_and_rotated_real_board(basis, shared_terrain):
    _moved(real_board("C", shared_terrain), basis, -0.2, 0.07, -0.5, seed=6)


def _modified(source, changed_region, replacement, basis, seed):
    x0, x1, y0, y1 = changed_region
    modified = source.replaced_region(x0, x1, y0, y1, replacement)
    lib = synthetic.course_library(source, n=40, walks=4, seed=seed)
    res = transfer(lib, source, modified, basis)
    hx, hy = GRID.half_extent
    reach = np.hypot(hx, hy)
    untouched = 0
    for fr, entry in zip(frames(lib), res.report["steps"]):
        if fr.x + reach < x0:                               # window wholly on the unchanged part
            untouched += 1
            assert entry["matched"], entry
            assert np.hypot(entry["x"] - fr.x, entry["y"] - fr.y) < POS_TOL
            assert angle_diff(entry["yaw"], fr.yaw) < YAW_TOL
        if entry["matched"]:
            inside = x0 <= entry["x"] <= x1 and y0 <= entry["y"] <= y1
            assert not inside, f"step {entry['step']} matched inside the changed part: {entry}"
    assert untouched >= 5
    return res


def test_modified_terrain_project_boards(basis):
    # The paper's experiment: the flat last part of a course gets new rocks.
    course = load_terrain("rocks1,flat")
    _modified(course, (0.75, course.extent[1], 0.0, course.extent[3]), project_board("rocks2"), basis, seed=1)


def test_modified_terrain_real_boards(basis, shared_terrain):
    course = load_terrain("real:B,real:FA", terrain_dir=shared_terrain)
    _modified(course, (0.74, course.extent[1], 0.0, course.extent[3]), real_board("D", shared_terrain), basis, seed=2)


# ---------------------------------------------------------------- options


def test_several_matches_per_step(basis):
    """On a course made of the same board twice, a step matches on both copies."""
    board = project_board("rocks1")
    lib = synthetic.standing_library(board, with_relief(board, synthetic.random_poses(board, 20, seed=7))[:4])
    twice = load_terrain("rocks1,rocks1")
    res = transfer(lib, board, twice, basis, max_matches=3, min_separation=0.1)
    for fr, entry in zip(frames(lib), res.report["steps"]):
        ms = entry["matches"]
        assert len(ms) >= 2
        xs = sorted(m["x"] for m in ms[:2])
        assert np.hypot(xs[0] - fr.x, ms[0]["y"] - fr.y) < 0.02 or np.hypot(xs[1] - fr.x - 0.61, 0) < 0.02
        assert xs[1] - xs[0] == pytest.approx(0.61, abs=0.02)
        for a in ms:
            for b in ms:
                if a is not b:
                    assert np.hypot(a["x"] - b["x"], a["y"] - b["y"]) >= 0.1 - 1e-9 - 0.02
    assert len(res.library) == sum(len(e["matches"]) for e in res.report["steps"])


def test_unrelated_terrain_is_not_matched(basis):
    src = project_board("rocks1")
    lib = synthetic.standing_library(src, with_relief(src, synthetic.random_poses(src, 30, seed=8), 0.008)[:6])
    lib2, report = transfer_library(lib, src, project_board("steps1"), basis)
    assert len(lib2) == report["matched"] == 0
    assert all("above the threshold" in e["reason"] for e in report["steps"])


# ---------------------------------------------------------------- bad input


def test_map_smaller_than_a_window(basis):
    hm = project_board("rocks1").cropped(0, 0.3, 0, 0.3)
    lib = synthetic.standing_library(project_board("rocks1"), [(0.3, 0.3, 0.0)])
    with pytest.raises(PlannerError, match="smaller than one feature window"):
        transfer(lib, project_board("rocks1"), hm, basis)


def test_step_whose_window_leaves_the_source_is_not_matched(basis):
    hm = project_board("rocks1")
    lib = synthetic.standing_library(hm, [(0.12, 0.3, 0.0), (0.3, 0.3, 0.0)])
    res = transfer(lib, hm, hm, basis)
    assert not res.report["steps"][0]["matched"]
    assert "leaves the source terrain" in res.report["steps"][0]["reason"]
    assert res.report["steps"][1]["matched"]


def test_bad_arguments(basis):
    hm = project_board("rocks1")
    lib = synthetic.standing_library(hm, [(0.3, 0.3, 0.0)])
    with pytest.raises(PlannerError, match="unknown matcher"):
        transfer(lib, hm, hm, basis, method="magic")
    with pytest.raises(PlannerError, match="must be a Library"):
        transfer("lib.npz", hm, hm, basis)
    with pytest.raises(PlannerError, match="HeightMap"):
        transfer(lib, hm, "rocks1", basis)


def test_progress_bar_draws_when_forced():
    import io
    s = io.StringIO()
    bar = Progress(4, "x", enabled=True, stream=s)
    for i in range(4):
        bar(i)
    assert "4/4" in s.getvalue() and s.getvalue().endswith("\n")
    quiet = io.StringIO()
    Progress(4, "x", stream=quiet)(0)            # not a TTY: silent
    assert quiet.getvalue() == ""


# ---------------------------------------------------------------- command line


def test_cli_transfer_writes_library_report_and_figure(tmp_path, capsys):
    src = tmp_path / "src.npz"
    assert planner_main(["synthetic", "-t", "rocks1", "-o", str(src), "-n", "6", "--seed", "3"]) == 0
    out = tmp_path / "out.npz"
    fig = tmp_path / "fig.png"
    rc = planner_main(["transfer", "--library", str(src), "--terrain", "rocks1", "--out", str(out),
                       "--figure", str(fig), "--yaw-step", "15"])
    assert rc == 0
    lib = Library.load(out)
    report = json.loads(out.with_suffix(".report.json").read_text())
    entries = report["libraries"][0]["steps"]
    assert len(entries) == 6
    assert len(lib) == sum(e["matched"] for e in entries)
    for e in entries:
        assert {"step", "matched"} <= set(e) and ({"x", "y", "yaw", "score"} <= set(e) or not e["matched"])
    assert all(s.source_library == "src" for s in lib.steps)
    assert fig.stat().st_size > 10_000
    assert "steps matched" in capsys.readouterr().out


def test_cli_bad_files_give_clear_errors(tmp_path, capsys):
    bogus = tmp_path / "bogus.npz"
    project_board("rocks1").save(bogus)                 # a terrain, not a library
    rc = planner_main(["transfer", "--library", str(bogus), "--terrain", "rocks1", "--out", str(tmp_path / "o.npz")])
    assert rc == 2
    assert "no header; not a trajlib library file" in capsys.readouterr().err
    src = tmp_path / "src.npz"
    synthetic.standing_library(project_board("rocks1"), [(0.3, 0.3, 0.0)], terrain_spec="rocks1").save(src)
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"junk")
    rc = planner_main(["transfer", "--library", str(src), "--terrain", str(junk), "--out", str(tmp_path / "o.npz")])
    assert rc == 2
    assert "cannot read .npz" in capsys.readouterr().err
    rc = planner_main(["transfer", "--library", str(src), "--terrain", "rocks1", "--out", str(tmp_path / "o.npz"),
                       "--basis", str(junk)])
    assert rc == 2
    assert "not a readable PCA basis" in capsys.readouterr().err


def test_cli_pca_builds_a_basis(tmp_path, capsys):
    out = tmp_path / "basis.npz"
    assert planner_main(["pca", "--out", str(out), "--boards", "rocks1,logs1", "--stride", "0.04"]) == 0
    b = PCABasis.load(out)
    assert [d["name"] for d in b.provenance["boards"]] == ["rocks1", "logs1"]
    assert "32 components" in capsys.readouterr().out


def test_library_error_type_is_the_foundations():
    with pytest.raises(LibraryError):
        Library.load("/nonexistent.npz")


def test_stored_features_transfer_without_the_source_terrain(basis, tmp_path):
    """A version 2 library carries its steps' features: transfer back home needs no source
    terrain and gives the matches it gives with it."""
    from planner.features import attach_features
    hm = project_board("rocks1")
    lib = synthetic.standing_library(hm, with_relief(hm, synthetic.random_poses(hm, 24, seed=5))[:6])
    assert attach_features(lib, hm, basis) == len(lib)
    lib = Library.load(lib.save(tmp_path / "v2.npz"))
    with_source = transfer(lib, hm, hm, basis)
    without = transfer(lib, None, hm, basis)
    assert_back_home(lib, without)
    for a, b in zip(with_source.report["steps"], without.report["steps"]):
        assert (a["x"], a["y"], a["yaw"]) == pytest.approx((b["x"], b["y"], b["yaw"]), abs=1e-9)
    assert without.report["source_terrain"] == "(stored features)"
    # Without stored features and without the terrain, a step cannot be matched, and says why.
    lib.feature_info = None
    res = transfer(lib, None, hm, basis)
    assert res.report["matched"] == 0
    assert "no source terrain" in res.report["steps"][0]["reason"]
