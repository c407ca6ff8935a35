"""tools/runlog.summarise on a made-up recording: what counts as a fall, the mode changes."""

from lcmtypes import executor_status_t, sim_state_t
from tools.runlog import summarise


def _events(end_mode, end_reason):
    sim, status = [], []
    for k in range(400):                          # 4 s at 100 Hz, walking 1 cm/s upright
        m = sim_state_t()
        m.pos = [0.3 + 0.0001 * k, 0.3, 0.14]
        m.quat = [1.0, 0.0, 0.0, 0.0]
        m.foot_pos = [[0.35, 0.38, 0.01], [0.35, 0.22, 0.01], [0.25, 0.38, 0.01], [0.25, 0.22, 0.01]]
        m.contact = [True] * 4
        sim.append((k * 10_000, m))
    for k in range(40):                           # status at 10 Hz: walk, then the end mode
        m = executor_status_t()
        m.mode, m.mode_name, m.reason = (2, "walk", "walking") if k < 30 else end_mode
        if k >= 30:
            m.reason = end_reason
        status.append((k * 100_000, m))
    return {"SIM_STATE": sim, "EXECUTOR_STATUS": status}


def test_a_tilt_estop_that_ends_the_walk_is_a_fall():
    s = summarise(_events((5, "estop", ""), "tilt: roll 0.51, pitch 0.02 rad beyond 0.5"))
    assert s.fell
    assert s.transitions[-1] == (3.0, "estop", "tilt: roll 0.51, pitch 0.02 rad beyond 0.5")
    assert s.transitions[0][1] == "walk"


def test_an_operator_estop_or_standing_is_not_a_fall():
    assert not summarise(_events((5, "estop", ""), "operator")).fell
    s = summarise(_events((1, "stand", ""), "standing"))
    assert not s.fell and 0.02 < s.distance < 0.04
