"""The shipped library (data/libraries): seven look-ahead demonstrations on two courses of the
project's hard boards (tools.demonstrator.SHIPPED_DEMONSTRATIONS). Transferred whole onto each
of its two terrains, every step demonstrated there comes back within 1 cm and 2 degrees of
where it was recorded (the paper's Fig. 8). Works on a fresh clone: the libraries carry their
height features and the boards are in data/boards."""


import numpy as np
import pytest

from common.config import REPO_ROOT
from common.frames import stance_frame
from common.library import Library
from common.terrain import load_terrain
from planner.transfer import transfer
from tools.demonstrator import LIBRARY_DIR, SHIPPED_DEMONSTRATIONS

POS_TOL = 0.01
YAW_TOL = np.radians(2.0)
DIR = REPO_ROOT / LIBRARY_DIR


@pytest.fixture(scope="module")
def libraries():
    out = {}
    for spec in SHIPPED_DEMONSTRATIONS:
        path = DIR / f"{spec.name}.npz"
        assert path.is_file(), f"{path} missing: `make libraries` rebuilds it"
        out[spec.name] = Library.load(path)
    return out


def test_seven_demonstrations_on_two_terrains_about_171_steps(libraries):
    terrains = {}
    for spec in SHIPPED_DEMONSTRATIONS:
        lib = libraries[spec.name]
        prov = lib.meta["provenance"]
        assert lib.terrain == prov["terrain_spec"] == spec.terrain
        assert {"script", "command", "created", "start"} <= set(prov)
        assert all(st.origin == "recorded" and st.feature is not None for st in lib.steps)
        assert abs(prov["start"]["yaw_deg"]) <= 45
        terrains.setdefault(spec.terrain, set()).add((prov["start"]["y"], prov["start"]["yaw_deg"]))
    assert sorted(len(v) for v in terrains.values()) == [3, 4]      # distinct lanes and headings
    total = sum(len(lib) for lib in libraries.values())
    assert 160 <= total <= 180, total


def test_transfer_onto_its_own_terrains_puts_every_step_back(libraries):
    libs = list(libraries.values())
    whole = Library([st for lib in libs for st in lib.steps], name="shipped", feature_info=libs[0].feature_info)
    for terrain in sorted({spec.terrain for spec in SHIPPED_DEMONSTRATIONS}):
        res = transfer(whole, None, load_terrain(terrain))          # stored features: no source terrain
        for st, entry in zip(whole.steps, res.report["steps"]):
            if libraries[st.source_library].terrain != terrain:
                continue
            fr = stance_frame(st.start_feet)
            assert entry["matched"], (st.source_library, entry)
            assert np.hypot(entry["x"] - fr.x, entry["y"] - fr.y) < POS_TOL, (st.source_library, entry, fr)
            assert abs(np.angle(np.exp(1j * (entry["yaw"] - fr.yaw)))) < YAW_TOL, (st.source_library, entry, fr)


def test_info_and_plot_work_on_the_shipped_files(tmp_path, capsys):
    from tools.library_tool import main
    path = DIR / f"{SHIPPED_DEMONSTRATIONS[0].name}.npz"
    assert main(["info", str(path)]) == 0
    assert "recorded" in capsys.readouterr().out
    out = tmp_path / "lib.png"
    assert main(["plot", str(path), "--out", str(out)]) == 0
    assert out.stat().st_size > 1000
