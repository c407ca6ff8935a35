"""`trajlib demo` without processes (--no-walk): the shipped library, its transfer onto one of
its own terrains (Fig. 8: every own step back home) and onto a course with new rocks on its
last part (Fig. 9: none matched there), and an offline plan of library and planned steps
(Fig. 10). The real-time part (the stack walking the plan) is `make demo` itself."""

import re

import numpy as np
import pytest

from common.terrain import load_terrain
from tools.demo import DemoError, library_files, main, modified_course


def test_the_offline_story_writes_its_figures_and_says_what_matched(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["--no-walk", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    for name in ("fig08_transfer_home.png", "fig09_transfer_modified.png", "fig10_plan.png", "summary.txt",
                 "modified_course.npz"):
        assert (out / name).stat().st_size > 500, name
        assert str(out / name) in text
    summary = (out / "summary.txt").read_text()
    assert "7 demonstrations, 171 steps" in summary
    back, own = (int(v) for v in re.search(r"own steps back home (\d+) of (\d+)", summary).groups())
    assert own > 0 and back == own, summary
    assert re.search(r"Fig\. 9 .* on the changed part 0\n", summary), summary
    rec, planned = (int(v) for v in re.search(r"plan \(offline\) +(\d+) recorded \+ (\d+) planned", summary).groups())
    assert rec > 0 and planned > 0, summary


def test_the_new_rocks_stand_on_the_level_of_the_part_they_replace():
    course = load_terrain("logs2_stones,logs3_stones")
    modified, (x0, x1, _, _) = modified_course(course, load_terrain("rocks2"), 0.3)
    assert x1 == pytest.approx(course.extent[1]) and x0 == pytest.approx(x1 - 0.3 * (x1 - course.extent[0]))
    changed = modified.z[:, modified.x > x0 + 0.01]
    before = modified.z[:, modified.x < x0 - 0.01]
    assert np.array_equal(before, course.z[:, course.x < x0 - 0.01])       # the rest untouched
    assert not np.allclose(changed, course.z[:, course.x > x0 + 0.01])      # new rocks there
    assert np.median(changed) == pytest.approx(np.median(course.z[:, course.x > x0 + 0.01]), abs=1e-3)
    assert "rocks2" in modified.name


def test_bad_library_and_goal_are_refused(tmp_path, capsys):
    with pytest.raises(DemoError, match="no library"):
        library_files(str(tmp_path))
    assert main(["--no-walk", "--out", str(tmp_path / "x"), "--goal", "5,0.3"]) == 2
    assert "off the course" in capsys.readouterr().err
