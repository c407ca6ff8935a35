"""The look-ahead demonstrator (tools/demonstrator.py): it crosses a board on which the plain
crawl falls, in simulated time, and its kept run segments into a library of recorded steps."""

import numpy as np
import pytest

from tools.demonstrator import SHIPPED_DEMONSTRATIONS, Demonstrator
from tools.harness import Harness

pytestmark = pytest.mark.slow
LANE = SHIPPED_DEMONSTRATIONS[0]          # rocks3_dense,rocks4_dense straight along +x
STEPS = 12


def start(spec):
    x, y, deg = spec.start
    return (x, y, float(np.radians(deg)))


def test_the_demonstrator_crosses_where_the_plain_crawl_falls():
    plain = Harness(LANE.terrain, start=start(LANE)).run([(0.0, 0.0, 0.0, 0.0), (2.0, *LANE.command)], 20.0)
    assert plain.fell, plain.reason                 # the board is hard enough

    h = Harness(LANE.terrain, start=start(LANE), record=True)
    demo = Demonstrator(h).demonstrate(LANE.command, max_steps=STEPS)
    assert demo.reached and len(demo.steps) == STEPS, demo.reason
    assert all(s.kept for s in demo.steps)
    assert h.sim.world.body_pose().pos[0] > plain.end[0] + 0.1     # well past where the crawl fell
    s = h.sim.world.state()
    assert np.abs(s.quat[1:3]).max() < 0.15                          # standing level at the end
    assert demo.tries.max() > 1                     # it had to roll back and choose somewhere

    lib, report = h.recording()
    assert len(lib) == STEPS and not report.dropped, report.summary()
    assert all(st.origin == "recorded" for st in lib.steps)


def test_the_demonstrator_needs_a_recording_harness():
    with pytest.raises(ValueError, match="record=True"):
        Demonstrator(Harness("flat"))
