"""Walking in-process (tools/harness.py): the executor core on the simulator core, through
the driver's CAN frames and the mocap estimator, in simulated time, so the figures repeat
from run to run whatever the machine's load."""

import pytest

from tools.harness import Harness

pytestmark = pytest.mark.slow
SCRIPT = [(0.0, 0.0, 0.0, 0.0), (3.0, 0.06, 0.0, 0.0)]


def test_walks_1_2_m_on_flat_ground():
    h = Harness("flat,flat,flat,flat")
    r = h.run(SCRIPT, 55.0)
    assert not r.fell, r.reason
    assert r.distance >= 1.2, (r.distance, r.reason)
    assert r.max_tilt < 0.5 and r.min_height > 0.06
    assert r.speed >= 0.025, r.speed      # the benchmark prints the figure; this bounds a regression


def test_walks_1_2_m_over_rock_boards(maybe_shared_terrain):
    # One run of a setting that still falls in about one run in four over the robustness
    # matrix (trajlib bench walk --matrix): this bounds a regression from the default start.
    course = "flat,real:B,real:C" if maybe_shared_terrain else "flat,rocks1,rocks2"
    h = Harness(course, terrain_dir=maybe_shared_terrain)
    r = h.run(SCRIPT, 60.0)
    assert not r.fell and r.distance >= 1.2, (r.distance, r.reason)
    assert r.max_tilt < 0.5 and r.min_height > 0.06
