"""`trajlib bench walk --boards`: fresh boards, the outcome of a run, presets in --compare."""

import json
import re

import numpy as np
import pytest

from benchmarks import bench_walk as bw
from executor.gait import GAIT_PRESETS
from tools.harness import STACK_LATENCY, RunResult


def _result(end_x, fell=False, reason=""):
    start = np.array([0.25, 0.3, 0.2])
    return RunResult("course", 10.0, start, np.array([end_x, 0.3, 0.2]), fell, reason, 4, 0.0, 0.1,
                     np.zeros((0, 4)), np.zeros((0, 4, 3)), 5.0)


def test_classify():
    assert bw.classify(_result(1.30), cross_x=1.22) == bw.CROSSED
    assert bw.classify(_result(1.10, reason="reached the end of the terrain"), cross_x=1.22) == bw.CROSSED
    assert bw.classify(_result(0.90), cross_x=1.22) == bw.STUCK
    assert bw.classify(_result(1.21), cross_x=1.22) == bw.STUCK
    # A fall is a fall wherever it happens, past the board or not.
    assert bw.classify(_result(0.40, fell=True, reason="roll 0.6"), cross_x=1.22) == bw.FELL
    assert bw.classify(_result(1.50, fell=True, reason="roll 0.6"), cross_x=1.22) == bw.FELL


def test_preset_in_compare(monkeypatch):
    monkeypatch.setitem(GAIT_PRESETS, "test_wide", {"stance_y": 0.095, "max_stride": 0.09})
    assert bw.parse_setting("preset=crawl") == (dict(GAIT_PRESETS["crawl"]), None)
    # Read at run time, mixed with KEY=NUMBER items: later items override the preset.
    gait, lat = bw.parse_setting("preset=test_wide,max_stride=0.1,pose_s=0.004", STACK_LATENCY)
    assert gait == {"stance_y": 0.095, "max_stride": 0.1}
    assert lat.pose_s == 0.004 and lat.command_s == STACK_LATENCY.command_s
    gait, _ = bw.parse_setting("max_stride=0.1, preset=test_wide")
    assert gait["max_stride"] == 0.09
    with pytest.raises(SystemExit, match="no gait preset 'nope'.*known: .*crawl.*test_wide"):
        bw.parse_setting("preset=nope")
    with pytest.raises(SystemExit, match="not KEY=NUMBER"):
        bw.parse_setting("no_such_key=1")


def test_board_settings():
    names = [n for n, _ in bw.board_settings([])]
    assert names == ["defaults"]            # preset=crawl is the defaults: no column of its own
    names = [n for n, _ in bw.board_settings(["max_stride=0.1", " preset=crawl "])]
    assert names == ["defaults", "max_stride=0.1", " preset=crawl "]
    names = [n for n, (_, lat) in bw.board_settings(["preset=crawl,max_stride=0.1"], STACK_LATENCY)]
    assert names == ["defaults with the stack's latency", "preset=crawl,max_stride=0.1"]
    assert all(lat == STACK_LATENCY for _, (_, lat) in bw.board_settings([], STACK_LATENCY))


def test_fresh_boards_spread_and_seeded():
    a = bw.fresh_boards(12, 9001)
    assert a == bw.fresh_boards(12, 9001)
    b = bw.fresh_boards(12, 9002)
    assert not {c["seed"] for c in a} & {c["seed"] for c in b}
    per_level = {g: [c["kind"] for c in a if c["group"] == g] for g in bw.FRESH_LEVELS}
    assert all(len(kinds) == 12 // len(bw.FRESH_LEVELS) for kinds in per_level.values())
    for g, kinds in per_level.items():
        assert set(kinds) == {k for k, _ in bw.FRESH_LEVELS[g]}
    # The boards are generated from the descriptions: flat, board, flat; the middle one rough.
    c = bw.fresh_boards(3, 9001)[2]
    hm = bw.course_map(c)
    x0, x1 = hm.meta["parts"][1]["x0"], hm.meta["parts"][1]["x1"]
    assert [p["name"] for p in hm.meta["parts"]][::2] == ["flat", "flat"]
    assert hm.meta["parts"][1]["name"] == f"{c['kind']}{c['seed']}"
    rough = hm.z[:, (hm.x > x0 + 0.01) & (hm.x < x1 - 0.01)]
    assert rough.max() > 0.01 and hm.z[:, hm.x < x0 - 0.01].max() == 0.0


def test_real_boards_leave_out_d(tmp_path):
    for name in ("A", "D", "W"):
        (tmp_path / f"board_{name}.npz").write_bytes(b"")
    assert [c["name"] for c in bw.real_boards(tmp_path)] == ["flat,real:A,flat", "flat,real:W,flat"]


def test_no_real_folder_is_a_note(monkeypatch, tmp_path, capsys):
    monkeypatch.setattr(bw, "SHARED", tmp_path / "absent")
    out = bw.board_eval(0, 1, bw.board_settings([]), include_real=True, duration=1.0)
    assert "absent" in capsys.readouterr().out
    assert out["courses"] == []


@pytest.mark.slow
def test_boards_tables(tmp_path, capsys):
    """Two fresh boards, a few seconds each: the defaults (preset=crawl is the same: no column)
    and a body so low that the run counts as a fall."""
    path = tmp_path / "walk.json"
    argv = ["--boards", "2", "--seed", "4242", "--no-real", "--duration", "6",
            "--compare", "body_height=0.05", "--json", str(path)]
    assert bw.main(argv) == 0
    text = capsys.readouterr().out
    assert "seed 4242" in text and "command: trajlib bench walk " + " ".join(argv) in text
    assert "preset=crawl is the defaults" in text
    assert re.search(r"\[1\] defaults: GaitConfig defaults\n"
                     r"\s+\[2\] body_height=0.05: \{'body_height': 0.05\}\n", text)
    data = json.loads(path.read_text())
    courses = bw.fresh_boards(2, 4242)
    assert [c["name"] for c in data["courses"]] == [c["name"] for c in courses]
    for i, c in enumerate(courses):
        row = next(line for line in text.splitlines() if line.startswith(c["name"] + " "))
        cells = row[len(c["name"]):].split()
        assert cells[0] == c["group"] and len(cells) == 1 + 3 * 2
        letters = cells[1::3]
        assert letters == [data["results"][k][i]["outcome"] for k in range(2)]
        assert letters[1] == bw.FELL
    for per in data["results"]:
        for r in per:
            assert (r["outcome"] == bw.FELL) == r["fell"]
            assert (r["outcome"] == bw.CROSSED) == (not r["fell"] and r["end_x"] > r["cross_x"])
            assert r["sim_time"] <= 6.0 + 1e-6
    summary = data["summary"]
    assert list(summary) == ["easy", "medium", "total"]
    for k, s in enumerate(data["settings"]):
        tot = summary["total"][s["name"]]
        assert tot["crossed"] + tot["fell"] + tot["stuck"] == tot["n"] == 2
        assert tot["fell"] == sum(r["fell"] for r in data["results"][k])
    assert summary["total"]["body_height=0.05"]["fell"] == 2
    row = next(line for line in text.splitlines() if line.startswith("total "))
    assert row.split()[1:3] == ["2", "{crossed}/{fell}/{stuck}".format(**summary["total"]["defaults"])]
