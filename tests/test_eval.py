"""`trajlib eval` on a small case: one short flat course, the four policies side by side,
repeatable in simulated time, the table and its JSON."""

import json

import pytest

from common.terrain import load_terrain
from planner.synthetic import walking_library
from tools.eval import POLICIES, Course, EvalConfig, EvalError, SourceLibrary, evaluate, main, table

COURSE = "flat,flat:0.25,0.305,0:0.5,0.305"


@pytest.fixture(scope="module")
def source():
    """A small synthetic library: one crawl walk on flat ground (the eval's own is bigger)."""
    lib = walking_library(load_terrain("flat,flat"), [(0.25, 0.305, 0.0, 0.6, 0.305)], name="walk")
    lib.terrain = "flat,flat"
    return SourceLibrary(lib, "flat,flat", "test walk")


@pytest.fixture(scope="module")
def rows(source):
    cfg = EvalConfig(duration_s=20.0, stand_s=2.0, jobs=1)
    return evaluate([Course.parse(COURSE)], POLICIES, cfg=cfg, source=source)[0]


def test_the_four_policies_run_side_by_side(rows):
    assert [r.policy for r in rows] == list(POLICIES)
    by = {r.policy: r for r in rows}
    print("\n" + table(rows))
    # Teleop walks straight on flat ground: it gets there by the crawl alone.
    assert by["teleop"].reached and not by["teleop"].fell and by["teleop"].recorded_steps == 0
    assert by["teleop"].planned_steps > 3 and by["teleop"].distance_m > 0.2
    # The footstep planner alone walks planned steps only; the library policy plays recorded ones.
    assert by["footsteps"].recorded_steps == 0 and by["footsteps"].planned_steps > 0
    assert by["library"].recorded_steps > 0
    for r in rows:
        assert r.time_s > 0 and r.speed_cm_s == pytest.approx(100 * r.distance_m / r.time_s, abs=0.02)


def test_bad_courses_and_policies_are_refused(source):
    with pytest.raises(EvalError, match="expected SPEC"):
        Course.parse("flat:0.25,0.3:1.0,0.3")
    with pytest.raises(EvalError, match="unknown policy"):
        evaluate([Course.parse("flat")], ("library", "walk"), source=source)
    assert main(["--course", "flat:x,0.3,0:1,0.3"]) == 2


def test_a_spec_with_colons_keeps_them():
    """Real boards are `real:NAME`: the start and goal are the trailing numeric parts."""
    c = Course.parse("flat,real:B")
    assert (c.spec, c.start, c.goal) == ("flat,real:B", (0.25, 0.305, 0.0), (1.0, 0.305))
    c = Course.parse("flat,real:E,rocks1:0.3,0.2,0.1:1.1,0.25")
    assert (c.spec, c.start, c.goal) == ("flat,real:E,rocks1", (0.3, 0.2, 0.1), (1.1, 0.25))
    with pytest.raises(EvalError, match="with numbers"):
        Course.parse("flat,real:B:0.25,y,0")


def test_json_table(tmp_path):
    out = tmp_path / "eval.json"
    assert main(["--course", "flat:0.25,0.305,0:0.35,0.305", "--policies", "teleop", "--duration", "8",
                 "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert [r["policy"] for r in doc["rows"]] == ["teleop"] and doc["rows"][0]["reached"]


def test_the_shipped_library_is_the_whole_set():
    """Every file of data/libraries, combined; stored features: no source terrain."""
    from common.library import Library
    from tools.eval import LIBRARY_DIR, source_library
    src = source_library()
    files = sorted(LIBRARY_DIR.glob("*.npz"))
    assert len(files) == 7 and src.terrain_spec is None
    assert len(src.library) == sum(len(Library.load(f)) for f in files)
    assert {s.source_library for s in src.library.steps} == {f.stem for f in files}
