"""Authenticated commands (common/auth.py, robot_driver): with a key, a forged or replayed
JOINT_COMMAND is rejected and counted, a valid one obeyed; an ESTOP stop from anyone stops,
a release only when signed. The core first (pure), then the driver process on real LCM and
python-can udp_multicast, with the executor's signing path and `trajlib teleop --key-file`."""

import copy
import os
import subprocess
import sys
import time

import numpy as np
import pytest

from common import mit_protocol as mp
from common.auth import MAC_LEN, Signer, Verifier, load_key, mac_of, parse_key, write_key
from common.config import load_actuators
from common.errors import ConfigError
from common.model import standing_pose
from lcmtypes import estop_t, joint_command_t
from robot_driver.driver import Driver
from robot_driver.echo_actuators import EchoActuators
from tools.processes import CanRecorder, LcmRecorder, commands_on_bus, start_driver, stop

TABLE = load_actuators()
WALL0 = 1_700_000_000_000_000
KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))


def wall(now):
    return WALL0 + int(now * 1e6)


def command(now, kp=7.5, seq=0):
    c = joint_command_t()
    c.utime, c.seq, c.mode = wall(now), seq, joint_command_t.MODE_PD
    c.q_des = list(standing_pose())
    c.qd_des, c.kp, c.kd, c.tau_ff = [0.0] * 12, [kp] * 12, [0.3] * 12, [0.0] * 12
    return c


def estop(now, stop, reason="test"):
    m = estop_t()
    m.utime, m.stop, m.reason = wall(now), stop, reason
    return m


def keyed_driver(key=KEY):
    d = Driver(TABLE, key=key)
    d.enter_frames(0.0)
    for a in TABLE.actuators:
        d.on_frame(a.bus, 0, mp.pack_reply(a.can_id, 0.0, 0.0, 0.0, a.ranges), 0.001)
    d.started = True
    return d


def signer(key=KEY, t0=WALL0):
    clock = iter(range(t0, t0 + 10**9))
    return Signer(key, clock_utime=lambda: next(clock))


def kps(frames):
    by_id = {a.can_id: a for a in TABLE.actuators}
    return [mp.unpack_command(f.data, by_id[f.can_id].ranges)[2] for f in frames]


# ---- the core --------------------------------------------------------------------------

def test_signed_message_survives_the_wire_and_any_change_breaks_it():
    s = signer()
    msg = s.sign("JOINT_COMMAND", command(0.0))
    wire = joint_command_t.decode(msg.encode())
    v = Verifier(KEY, "JOINT_COMMAND")
    assert wire.mac_len == MAC_LEN and v.check(wire) is None
    for field, value in (("kp", [20.0] * 12), ("utime", wire.utime + 1), ("auth_seq", wire.auth_seq + 5),
                         ("mode", joint_command_t.MODE_LIMP)):
        altered = copy.copy(wire)
        setattr(altered, field, value)
        assert v.check(altered).startswith("unauthenticated"), field
    assert Verifier(OTHER_KEY, "JOINT_COMMAND").check(wire).startswith("unauthenticated")
    # The channel is inside the MAC: a signed message is no good on another channel.
    assert Verifier(KEY, "ESTOP").check(wire).startswith("unauthenticated")
    # The MAC is over the encoding with the MAC emptied, so it does not depend on itself.
    assert mac_of(KEY, "JOINT_COMMAND", wire) == bytes(wire.mac)


def test_sequence_rises_across_a_restarted_sender():
    first = Signer(KEY)
    a = [first.sign("JOINT_COMMAND", command(0.0)).auth_seq for _ in range(3)]
    second = Signer(KEY)            # a restart: starts from the wall clock, above the last
    b = second.sign("JOINT_COMMAND", command(0.0)).auth_seq
    assert a == sorted(set(a)) and b > a[-1]


def test_driver_with_key_rejects_unsigned_forged_and_replayed_obeys_signed():
    d = keyed_driver()
    s = signer()
    assert d.on_command(command(0.01), 0.01, wall(0.01)) == []            # unsigned
    forged = Signer(OTHER_KEY).sign("JOINT_COMMAND", command(0.02))
    assert d.on_command(forged, 0.02, wall(0.02)) == []                   # another key
    good = s.sign("JOINT_COMMAND", command(0.03, kp=9.0))
    frames = d.on_command(good, 0.03, wall(0.03))
    assert frames and np.allclose(kps(frames), 9.0, atol=0.01)
    assert d.watchdog == "ok"
    assert d.on_command(joint_command_t.decode(good.encode()), 0.04, wall(0.04)) == []   # replayed
    st = d.status(0.05, wall(0.05))
    assert st.auth_required
    assert (st.commands_received, st.commands_rejected) == (4, 3)
    assert (st.commands_unauthenticated, st.commands_replayed) == (2, 1)
    assert st.last_rejected.startswith("replayed")
    # An authentic command is still validated: a signed stale one is late.
    late = s.sign("JOINT_COMMAND", command(-1.0))
    assert d.on_command(late, 0.06, wall(0.06)) == []
    assert d.status(0.06, wall(0.06)).commands_late == 1


def test_driver_without_key_accepts_unsigned():
    d = Driver(TABLE)
    d.started = True
    assert d.on_command(command(0.01), 0.01, wall(0.01))
    assert not d.status(0.02, wall(0.02)).auth_required


def test_estop_stop_from_anyone_release_only_signed():
    d = keyed_driver()
    s = signer()
    d.on_command(s.sign("JOINT_COMMAND", command(0.01)), 0.01, wall(0.01))
    assert d.watchdog == "ok"
    frames = d.on_estop(True, "anyone", 0.02, estop(0.02, True, "anyone"), wall(0.02))   # unsigned stop
    assert d.estop and d.watchdog == "damping" and max(kps(frames)) == 0
    for m in (estop(0.03, False), Signer(OTHER_KEY).sign("ESTOP", estop(0.03, False))):
        assert d.on_estop(False, "release", 0.03, m, wall(0.03)) == []
    assert d.on_estop(False, "release", 0.03, None, wall(0.03)) == []    # no message at all
    assert d.estop and d.c.releases_rejected == 3
    # A signed release stamped long ago is refused too; a fresh one releases.
    old = Signer(KEY, clock_utime=lambda: WALL0).sign("ESTOP", estop(-5.0, False))
    assert d.on_estop(False, "release", 0.04, old, wall(0.04)) == [] and d.estop
    ok = signer(KEY, WALL0 + 10**6).sign("ESTOP", estop(0.05, False))
    d.on_estop(False, "release", 0.05, ok, wall(0.05))
    assert not d.estop and d.c.releases_rejected == 4
    # ... and the same release replayed after a new stop does not release again.
    d.on_estop(True, "again", 0.06, estop(0.06, True), wall(0.06))
    d.on_estop(False, "release", 0.07, estop_t.decode(ok.encode()), wall(0.07))
    assert d.estop and d.c.releases_rejected == 5
    assert d.status(0.08, wall(0.08)).releases_rejected == 5


def test_key_files(tmp_path):
    path = tmp_path / "key"
    key = write_key(path)
    assert load_key(path) == key and len(key) == 32
    os.chmod(path, 0o644)
    with pytest.raises(ConfigError, match="readable by others"):
        load_key(path)
    with pytest.raises(ConfigError, match="not found"):
        load_key(tmp_path / "missing")
    with pytest.raises(ConfigError, match="hexadecimal"):
        parse_key("not hex")
    with pytest.raises(ConfigError, match="at least 16"):
        parse_key("abcd")


# ---- the process -----------------------------------------------------------------------

@pytest.fixture
def keyed_rig(lcm_url, can_port, tmp_path):
    table = TABLE.with_bus(port=can_port)
    echo = EchoActuators(table, table.buses["main"].open()).start()
    canrec = CanRecorder(can_port)
    lcmrec = LcmRecorder(lcm_url)
    key_path = tmp_path / "key"
    write_key(key_path, KEY)
    log = tmp_path / "driver.log"
    proc = start_driver(lcm_url, can_port, "--key-file", key_path, log_path=log)
    ok = lcmrec.wait_for(lambda: (s := lcmrec.last("DRIVER_STATUS")) is not None and all(s.enabled)
                         or proc.poll() is not None, 15.0)
    assert ok and proc.poll() is None, log.read_text()
    yield canrec, lcmrec, key_path, lcm_url
    stop(proc)
    lcmrec.close()
    canrec.close()
    echo.close()


def send(lcmrec, channel, msg):
    lcmrec.bus.publish(channel, msg)


def stream(lcmrec, seconds, make, rate=100.0):
    t0 = time.monotonic()
    for k in range(int(seconds * rate)):
        send(lcmrec, "JOINT_COMMAND", make(k))
        time.sleep(max(0.0, t0 + (k + 1) / rate - time.monotonic()))


def stream_until_ok(lcmrec, make, timeout=3.0):
    """Stream commands at 100 Hz until the driver reports its watchdog ok (a loaded machine
    delays the 10 Hz DRIVER_STATUS, and the driver itself); the last status either way."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        stream(lcmrec, 0.1, make)
        st = lcmrec.last("DRIVER_STATUS")
        if st.watchdog == "ok":
            return st
    return st


def pd_kps_since(canrec, t):
    return [c[2][2] for c in commands_on_bus(canrec.get()) if c[0] >= t]


def now_command(kp):
    c = command(0.0, kp=kp)
    c.utime = time.time_ns() // 1000
    return c


@pytest.mark.slow
def test_driver_process_with_key(keyed_rig):
    canrec, lcmrec, key_path, lcm_url = keyed_rig
    s = Signer(load_key(key_path))
    forger = Signer(OTHER_KEY)
    base = lcmrec.last("DRIVER_STATUS")
    # Forged (another key) and unsigned commands at 100 Hz: never obeyed, counted.
    t0 = time.time()
    stream(lcmrec, 0.5, lambda k: forger.sign("JOINT_COMMAND", now_command(12.0)) if k % 2
           else now_command(12.0))
    time.sleep(0.2)
    st = lcmrec.last("DRIVER_STATUS")
    assert st.auth_required and st.commands_unauthenticated - base.commands_unauthenticated >= 40
    assert st.watchdog != "ok" and not any(abs(kp - 12.0) < 0.1 for kp in pd_kps_since(canrec, t0))
    # Signed commands: obeyed. Replays of one of them: rejected and counted.
    t1 = time.time()
    signed = []
    stream(lcmrec, 0.5, lambda k: signed.append(s.sign("JOINT_COMMAND", now_command(9.0))) or signed[-1])
    st = stream_until_ok(lcmrec, lambda k: signed.append(s.sign("JOINT_COMMAND", now_command(9.0))) or signed[-1])
    assert st.watchdog == "ok", st.last_rejected
    assert sum(abs(kp - 9.0) < 0.1 for kp in pd_kps_since(canrec, t1)) >= 12 * 30
    before = lcmrec.last("DRIVER_STATUS").commands_replayed
    for m in signed[-10:]:
        send(lcmrec, "JOINT_COMMAND", m)
    time.sleep(0.3)
    st = lcmrec.last("DRIVER_STATUS")
    assert st.commands_replayed - before == 10 and st.last_rejected.startswith(("replayed", "late"))
    # An unsigned ESTOP stop from anyone: damping at once, signed commands refused meanwhile.
    send(lcmrec, "ESTOP", estop(0.0, True, "anyone"))
    t2 = time.time()
    stream(lcmrec, 0.3, lambda k: s.sign("JOINT_COMMAND", now_command(9.0)))
    time.sleep(0.1)
    assert lcmrec.last("DRIVER_STATUS").watchdog in ("damping", "limp")
    assert all(kp == 0.0 for kp in pd_kps_since(canrec, t2 + 0.05))
    # An unsigned release is refused; `trajlib teleop --release --key-file` releases.
    send(lcmrec, "ESTOP", estop(0.0, False))
    time.sleep(0.2)
    assert lcmrec.last("DRIVER_STATUS").releases_rejected >= 1
    env = dict(os.environ, LCM_DEFAULT_URL=lcm_url)
    r = subprocess.run([sys.executable, "-m", "tools.teleop", "--release", "--key-file", str(key_path)],
                       env=env, capture_output=True, text=True, timeout=30)
    assert r.returncode == 0, r.stderr
    st = stream_until_ok(lcmrec, lambda k: s.sign("JOINT_COMMAND", now_command(9.0)))
    assert st.watchdog == "ok", (st.last_rejected, st.releases_rejected, r.stdout, r.stderr)


@pytest.mark.slow
def test_executor_process_signs_its_commands(lcm_url, tmp_path):
    from common.bus import Bus
    key_path = tmp_path / "key"
    write_key(key_path, KEY)
    got = []
    bus = Bus(lcm_url)
    bus.subscribe("JOINT_COMMAND", joint_command_t, lambda m, ch: got.append(m))
    bus.start()
    env = dict(os.environ, LCM_DEFAULT_URL=lcm_url)
    proc = subprocess.run([sys.executable, "-m", "executor", "--duration", "1.5", "--key-file", str(key_path)],
                          env=env, capture_output=True, text=True, timeout=60)
    bus.close()
    assert proc.returncode == 0, proc.stdout[-2000:]
    assert len(got) > 50
    v = Verifier(KEY, "JOINT_COMMAND")
    for m in got:                                  # every one authentic, each sequence new
        assert v.check(m) is None, v.check(m)
        v.accept(m)
    assert Verifier(OTHER_KEY, "JOINT_COMMAND").check(got[0]).startswith("unauthenticated")


def test_executor_with_key_resets_its_estop_only_on_a_signed_release():
    """The executor's inputs obey any ESTOP stop; with a key, only a signed, fresh release
    clears the latch (an unsigned one is refused and counted), as at the driver."""
    from common.bus import now_utime
    from executor.inputs import Inputs

    def estop(stop, sign=None):
        m = estop_t()
        m.utime, m.stop, m.reason = now_utime(), stop, "test"
        return sign.sign("ESTOP", m) if sign is not None else m

    inputs = Inputs(release_verifier=Verifier(KEY, "ESTOP"))
    inputs.receive("ESTOP", estop(True), 0.0)                    # anyone may stop
    assert inputs.tick_input(0.01).estop
    inputs.receive("ESTOP", estop(False), 0.1)                   # unsigned release
    inputs.receive("ESTOP", estop(False, Signer(OTHER_KEY)), 0.2)   # another key
    assert inputs.tick_input(0.3).estop and inputs.bad["ESTOP"] == 2
    assert "release refused" in inputs.last_bad
    signed = estop(False, Signer(KEY))
    inputs.receive("ESTOP", signed, 0.4)
    inp = inputs.tick_input(0.5)
    assert not inp.estop and inp.request == "reset"
    inputs.receive("ESTOP", estop(True), 0.6)
    inputs.receive("ESTOP", copy.deepcopy(signed), 0.7)          # the same release, replayed
    assert inputs.tick_input(0.8).estop and "replayed" in inputs.last_bad
    plain = Inputs()                                             # no key: any release
    plain.receive("ESTOP", estop(True), 0.0)
    plain.receive("ESTOP", estop(False), 0.1)
    assert not plain.tick_input(0.2).estop
