"""tools/falls.py: a fall on a short course is detected and explained, and the verdict
picks the event that started the chain."""

import numpy as np

from common.terrain import HeightMap
from tools.falls import FallReport, StepRecord, resolve_terrain, story, verdict, watch


def _step(index, leg, t, **kw):
    st = StepRecord(index, leg, t, t + 0.3, t + 0.6, np.zeros(3), np.array([0.5, 0.2, 0.0103]),
                    dict(slope=0.0, rough=0.0, edge=0.0, dist=0.0, shin=0.0, h=0.0, h0=0.0),
                    np.zeros(2), np.zeros((4, 3)), t_end=t + 0.8)
    for k, v in kw.items():
        setattr(st, k, v)
    return st


def _report(steps, t_fall, height=0.1, roll=0.6):
    return FallReport("test", True, "fell", 0.5, t_fall, steps, t_fall, np.array([roll, 0.0, 0.0]), height)


def test_verdict_picks_the_first_serious_event_before_the_onset():
    a = _step(0, 3, 10.0, landed=np.array([0.5, 0.2, 0.0303]), t_contact=10.5,
              first={"early_touchdown": 10.5})
    b = _step(1, 1, 10.8, other_contacts={"front_right_lower_leg_col (swing)": 3},
              first={"shin_contact": 11.0, "onset": 11.4}, max_tilt_err=0.3)
    cause, text = verdict(_report([a, b], 11.6))
    assert cause == "early_touchdown"
    assert "2.0 cm above" in text and "step 0" in text


def test_verdict_ignores_events_long_before_the_onset_and_reports_sinking():
    old = _step(0, 3, 1.0, stance_slip={1: 0.05}, first={"stance_slip": 1.2})
    calm = _step(1, 1, 9.0)
    last = _step(2, 2, 10.0, knee_sat_s=0.2, first={"knee_saturated": 10.3, "onset": 10.5})
    cause, _ = verdict(_report([old, calm, last], 10.8, height=0.058, roll=0.1))
    assert cause == "body_sank"


def test_fresh_board_specs():
    hm = resolve_terrain("flat,rocks:3:50,flat")
    assert hm.extent[1] > 1.5 and hm.z.max() > 0.01


def test_a_fall_off_a_ledge_is_detected_and_explained():
    # A 12 cm ledge 30 cm in front of the start: the front feet cannot reach the floor below.
    x = np.arange(0.0, 1.2001, 0.005)
    y = np.arange(0.0, 0.6001, 0.005)
    z = np.where(x[None, :] < 0.55, 0.12, 0.0) * np.ones((y.size, 1))
    hm = HeightMap(x, y, z, "ledge")
    from executor.gait import GaitConfig
    # The step-by-step crawl (CrawlGait), which falls.py follows plan by plan.
    gait = {"style": "crawl"} if "style" in GaitConfig.__dataclass_fields__ else None
    rep = watch(hm, seconds=25.0, gait=gait)
    assert rep.fell, rep.reason
    assert rep.cause and rep.verdict
    assert rep.steps and rep.steps[-1].t_plan <= rep.t_fall
    assert any(st.landed is not None for st in rep.steps)
    text = story(rep)
    assert "FELL" in text and "verdict" in text and "foothold" in text
