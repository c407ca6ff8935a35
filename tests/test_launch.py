"""Tests of the launcher (tools/launch.py): parsing and validation of launch files, and
real subprocesses started, restarted, prefixed and stopped, with no orphans left behind.

Liveness is checked through /proc, independently of the launcher's own helpers."""

from __future__ import annotations

import json
import os
import queue
import re
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

from common.errors import ConfigError
from tools.launch import Launcher, LaunchSpec, check_launch, load_launch_file, main

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable

# A child that starts a grandchild which ignores SIGINT (so only the group escalation to
# SIGTERM kills it), reports both pids, then waits.
PARENT = textwrap.dedent("""
    import os, subprocess, time
    g = subprocess.Popen(["sh", "-c", "trap '' INT; exec sleep 60"])
    print("pids", os.getpid(), g.pid, flush=True)
    if os.environ.get("MARKER"):
        open(os.environ["MARKER"], "w").close()
    time.sleep(60)
""")
# Exits with 3 once the PARENT has started its grandchild.
QUITTER = textwrap.dedent("""
    import os, sys, time
    while not os.path.exists(os.environ["MARKER"]):
        time.sleep(0.01)
    sys.exit(3)
""")
SLEEPER = "import os, time; print('up', os.getpid(), flush=True); time.sleep(60)"


# --------------------------------------------------------------------------- helpers


def toml_command(*args: str) -> str:
    return json.dumps(list(args))  # a JSON array of strings is a valid TOML array


def write(tmp_path: Path, text: str, name: str = "launch.toml") -> Path:
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


class Sink:
    """A text stream that collects lines and lets a test wait for one."""

    def __init__(self):
        self._cond = threading.Condition()
        self._buf = ""
        self.lines: list[str] = []

    def write(self, text: str) -> int:
        with self._cond:
            self._buf += text
            *done, self._buf = self._buf.split("\n")
            self.lines.extend(done)
            self._cond.notify_all()
        return len(text)

    def flush(self):
        pass

    def isatty(self):
        return False

    def wait_for(self, pattern: str, timeout: float = 10.0) -> re.Match:
        regex = re.compile(pattern)
        end = time.monotonic() + timeout
        with self._cond:
            while True:
                for line in self.lines:
                    m = regex.search(line)
                    if m:
                        return m
                left = end - time.monotonic()
                if left <= 0:
                    raise AssertionError(f"no line matching {pattern!r} in {self.lines!r}")
                self._cond.wait(left)


def proc_state(pid: int) -> tuple[str, int] | None:
    """(state, pgrp) of a live process, None if it is gone or a zombie."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except (FileNotFoundError, ProcessLookupError):
        return None
    fields = stat[stat.rfind(")") + 2:].split()
    if fields[0] in ("Z", "X"):
        return None
    return fields[0], int(fields[2])


def group_members(pgid: int) -> list[int]:
    members = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            st = proc_state(int(entry.name))
            if st is not None and st[1] == pgid:
                members.append(int(entry.name))
    return members


def assert_all_gone(pids=(), pgids=(), timeout: float = 2.0):
    """Everything must be gone by the time the launcher returned (a grace for /proc on a busy machine)."""
    end = time.monotonic() + timeout
    while True:
        alive = [p for p in pids if proc_state(p) is not None]
        groups = {g: group_members(g) for g in pgids}
        groups = {g: m for g, m in groups.items() if m}
        if not alive and not groups:
            return
        if time.monotonic() > end:
            for p in alive:  # do not leak into the rest of the suite
                os.kill(p, signal.SIGKILL)
            for g in groups:
                os.killpg(g, signal.SIGKILL)
            raise AssertionError(f"left running: pids {alive}, groups {groups}")
        time.sleep(0.02)


class Running:
    """A Launcher running in a thread, so a test can watch it and never hang on it."""

    def __init__(self, spec: LaunchSpec, duration: float | None = None):
        self.sink = Sink()
        self.launcher = Launcher(spec, out=self.sink)
        self.rc: int | None = None
        self.t0 = time.monotonic()
        self.thread = threading.Thread(target=self._run, args=(duration,), daemon=True)
        self.thread.start()

    def _run(self, duration):
        self.rc = self.launcher.run(duration=duration)

    def join(self, timeout: float = 30.0) -> int:
        self.thread.join(timeout)
        if self.thread.is_alive():
            for _ in range(4):
                self.launcher.stop()
                time.sleep(0.5)
            raise AssertionError("launcher did not finish")
        self.elapsed = time.monotonic() - self.t0
        return self.rc

    @property
    def pids(self) -> list[int]:
        return [pid for _, pid in self.launcher.started]


# --------------------------------------------------------------------------- parsing


def test_defaults_and_string_command(tmp_path):
    path = write(tmp_path, """
        [[process]]
        name = "sim"
        command = "trajlib sim --terrain 'flat board'"
    """)
    spec = load_launch_file(path, environ={})
    assert spec.name == "launch"
    assert spec.log_dir is None
    (sim,) = spec.processes
    assert sim.command == ("trajlib", "sim", "--terrain", "flat board")
    assert sim.cwd == tmp_path.resolve()
    assert sim.required is True
    assert sim.restart == "never" and sim.max_restarts == 3 and sim.restart_delay == 0.5
    assert sim.start_delay == 0.0 and sim.stop_timeout == 3.0
    assert sim.stop_signal == signal.SIGINT
    assert sim.stop_signals == (signal.SIGINT, signal.SIGTERM, signal.SIGKILL)
    assert sim.env == {"LAUNCH_DIR": str(tmp_path.resolve())}


def test_all_keys_and_expansion(tmp_path):
    path = write(tmp_path, """
        [launch]
        name = "demo"
        env = { BASE = "${HOME_X}/base", URL = "udpm://239.255.76.67:${PORT:-7667}?ttl=0" }
        stop_timeout = 1.5
        log_dir = "out/${BASE_NAME:-logs}"

        [[process]]
        name = "a"
        command = ["prog", "${BASE}", "${LAUNCH_DIR}/x", "$${LITERAL}", "${OWN}", "$HOME"]
        env = { OWN = "${BASE}/own", NUM = 3 }
        cwd = "sub/${OWN_DIR:-dir}"
        required = false
        restart = "on-failure"
        max_restarts = 5
        restart_delay = 0.1
        start_delay = 2
        stop_signal = "term"
        stop_timeout = 0.25

        [[process]]
        name = "b"
        command = ["prog"]
    """)
    here = str(tmp_path.resolve())
    spec = load_launch_file(path, environ={"HOME_X": "/h"})
    a, b = spec.processes
    assert spec.name == "demo" and spec.stop_timeout == 1.5
    assert spec.log_dir == tmp_path.resolve() / "out" / "logs"
    assert a.command == ("prog", "/h/base", f"{here}/x", "${LITERAL}", "/h/base/own", "$HOME")
    assert a.env == {
        "BASE": "/h/base", "URL": "udpm://239.255.76.67:7667?ttl=0",
        "OWN": "/h/base/own", "NUM": "3", "LAUNCH_DIR": here,
    }
    assert a.cwd == tmp_path.resolve() / "sub" / "dir"
    assert (a.required, a.restart, a.max_restarts) == (False, "on-failure", 5)
    assert (a.restart_delay, a.start_delay, a.stop_timeout) == (0.1, 2.0, 0.25)
    assert a.stop_signals == (signal.SIGTERM, signal.SIGKILL)
    assert b.stop_timeout == 1.5  # the global default
    assert "OWN" not in b.env

    # --env values win over the file and are visible to ${...} everywhere.
    spec = load_launch_file(path, environ={"HOME_X": "/h"},
                            extra_env={"BASE": "/cli", "PORT": "7700"})
    a = spec.process("a")
    assert a.env["BASE"] == "/cli" and a.env["OWN"] == "/cli/own"
    assert a.env["URL"] == "udpm://239.255.76.67:7700?ttl=0"
    assert spec.process("b").env["BASE"] == "/cli"


def test_only_selects_processes(tmp_path):
    path = write(tmp_path, """
        [[process]]
        name = "a"
        command = ["x"]
        [[process]]
        name = "b"
        command = ["x"]
        [[process]]
        name = "c"
        command = ["x"]
    """)
    spec = load_launch_file(path)
    assert [p.name for p in spec.only(["c", "a"]).processes] == ["a", "c"]
    with pytest.raises(ConfigError, match="--only d"):
        spec.only(["d"])


def test_example_launch_file_is_valid():
    spec = load_launch_file(ROOT / "config" / "example_launch.toml",
                            environ={**os.environ, "HOME": "/home/x"})
    names = [p.name for p in spec.processes]
    assert "sim" in names and "logger" in names
    assert spec.process("logger").stop_signal == signal.SIGINT
    assert all(p.env["LCM_DEFAULT_URL"].startswith("udpm://") for p in spec.processes)


PROC = '[[process]]\nname = "sim"\ncommand = ["x"]\n'
CONFIG_ERRORS = {
    "unknown process key": ('[[process]]\nname = "sim"\ncomand = ["x"]\n',
                            ["process 'sim'", "'comand'", "did you mean 'command'"]),
    "unknown launch key": ('[launch]\nstop_timout = 1\n' + PROC, ["[launch]", "'stop_timout'"]),
    "unknown top-level key": ('[[processes]]\nname = "sim"\n', ["'processes'"]),
    "missing command": ('[[process]]\nname = "sim"\n', ["process 'sim'", "'command'"]),
    "missing name": ('[[process]]\ncommand = ["x"]\n', ["process #1", "'name'"]),
    "duplicate name": (PROC + PROC, ["process 'sim'", "duplicate", "'name'"]),
    "bad name": ('[[process]]\nname = "a b"\ncommand = ["x"]\n', ["'name'"]),
    "wrong type": (PROC + "required = \"yes\"\n", ["process 'sim'", "'required'"]),
    "int for bool": (PROC + "required = 1\n", ["'required'"]),
    "bad restart": (PROC + 'restart = "sometimes"\n', ["'restart'", "sometimes", "on-failure"]),
    "float max_restarts": (PROC + "max_restarts = 1.5\n", ["'max_restarts'"]),
    "negative delay": (PROC + "start_delay = -1\n", ["'start_delay'"]),
    "bad stop signal": (PROC + 'stop_signal = "SIGFOO"\n', ["'stop_signal'", "SIGFOO"]),
    "bad env value": (PROC + "env = { X = [1] }\n", ["'env.X'"]),
    "empty command": ('[[process]]\nname = "sim"\ncommand = []\n', ["'command'", "empty"]),
    "non-string arg": ('[[process]]\nname = "sim"\ncommand = ["x", 1]\n', ["'command'"]),
    "undefined variable": ('[[process]]\nname = "sim"\ncommand = ["x", "${NOPE_X}"]\n',
                           ["process 'sim'", "'command'", "${NOPE_X}"]),
    "single process table": ('[process]\nname = "sim"\ncommand = ["x"]\n', ["[[process]]"]),
    "no processes": ('[launch]\nname = "x"\n', ["[[process]]"]),
    "bad toml": ('[[process]\nname = "sim"\n', ["not valid TOML"]),
}


@pytest.mark.parametrize("case", CONFIG_ERRORS)
def test_config_errors_name_file_process_and_key(tmp_path, case):
    body, expected = CONFIG_ERRORS[case]
    path = write(tmp_path, body)
    with pytest.raises(ConfigError) as info:
        load_launch_file(path, environ={})
    message = str(info.value)
    assert str(path) in message
    for part in expected:
        assert part in message
    assert "\n" not in message


# --------------------------------------------------------------------------- running


def test_required_exit_stops_all_and_leaves_no_orphans(tmp_path):
    marker = tmp_path / "ready"
    path = write(tmp_path, f"""
        [launch]
        stop_timeout = 0.4
        env = {{ MARKER = "${{LAUNCH_DIR}}/ready" }}

        [[process]]
        name = "parent"
        command = {toml_command(PY, "-c", PARENT)}

        [[process]]
        name = "quitter"
        command = {toml_command(PY, "-c", QUITTER)}

        [[process]]
        name = "bystander"
        required = false
        command = {toml_command(PY, "-c", SLEEPER)}
    """)
    run = Running(load_launch_file(path))
    m = run.sink.wait_for(r"^\[parent\] pids (\d+) (\d+)$")
    parent_pid, grandchild = int(m[1]), int(m[2])
    assert proc_state(grandchild) is not None
    assert proc_state(grandchild)[1] == parent_pid  # the grandchild is in the child's group
    assert run.join() == 1
    assert marker.exists()
    assert run.launcher.returncodes["quitter"] == [3]
    assert [name for name, _ in run.launcher.started] == ["parent", "quitter", "bystander"]
    assert_all_gone(pids=run.pids + [grandchild], pgids=run.pids)
    # SIGINT killed the parent but not the grandchild, which needed the group's SIGTERM.
    assert run.elapsed >= 0.4


def test_leftovers_of_an_exited_leader_are_stopped(tmp_path):
    orphan_maker = PARENT.replace("time.sleep(60)", "")  # exits at once, grandchild stays
    path = write(tmp_path, f"""
        [launch]
        stop_timeout = 0.2
        [[process]]
        name = "shortlived"
        required = false
        command = {toml_command(PY, "-c", orphan_maker)}
        [[process]]
        name = "anchor"
        command = {toml_command(PY, "-c", SLEEPER)}
    """)
    run = Running(load_launch_file(path))
    m = run.sink.wait_for(r"^\[shortlived\] pids (\d+) (\d+)$")
    grandchild = int(m[2])
    end = time.monotonic() + 5
    while proc_state(grandchild) is not None and time.monotonic() < end:
        time.sleep(0.02)
    alive_after_cleanup = proc_state(grandchild) is not None
    assert run.thread.is_alive()  # cleaned up while the launch goes on
    run.launcher.stop()
    assert run.join() == 0
    assert not alive_after_cleanup
    assert run.launcher.returncodes["shortlived"] == [0]
    assert_all_gone(pids=run.pids + [grandchild], pgids=run.pids)


def test_duration_stops_cleanly_with_status_0(tmp_path):
    path = write(tmp_path, f"""
        [[process]]
        name = "one"
        command = {toml_command(PY, "-c", SLEEPER)}
        [[process]]
        name = "two"
        command = {toml_command(PY, "-c", SLEEPER)}
        start_delay = 0.1
    """)
    run = Running(load_launch_file(path), duration=0.6)
    assert run.join() == 0
    assert 0.6 <= run.elapsed < 15   # not before the duration; the upper bound catches only a hang
    run.sink.wait_for(r"^\[one\] up \d+$", timeout=0)
    run.sink.wait_for(r"^\[two\] up \d+$", timeout=0)
    assert len(run.launcher.started) == 2
    assert_all_gone(pids=run.pids, pgids=run.pids)


def test_escalation_sigterm_then_sigkill(tmp_path):
    ignore_int = ("import signal, time; signal.signal(signal.SIGINT, signal.SIG_IGN); "
                  "print('ready', flush=True); time.sleep(60)")
    ignore_both = textwrap.dedent("""
        import signal, time
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, lambda *a: print("got TERM", flush=True))
        print("ready", flush=True)
        while True:
            time.sleep(1)
    """)
    path = write(tmp_path, f"""
        [launch]
        stop_timeout = 0.3
        [[process]]
        name = "stubborn"
        command = {toml_command(PY, "-c", ignore_int)}
        [[process]]
        name = "mule"
        command = {toml_command(PY, "-c", ignore_both)}
    """)
    run = Running(load_launch_file(path))
    run.sink.wait_for(r"^\[stubborn\] ready$")
    run.sink.wait_for(r"^\[mule\] ready$")
    t_stop = time.monotonic()
    run.launcher.stop()
    assert run.join() == 0  # we asked; being stubborn is not a failure
    took = time.monotonic() - t_stop
    assert run.launcher.returncodes["stubborn"] == [-signal.SIGTERM]
    assert run.launcher.returncodes["mule"] == [-signal.SIGKILL]
    run.sink.wait_for(r"^\[mule\] got TERM$", timeout=0)
    assert 0.6 <= took < 15   # two stop_timeout steps waited; the upper bound catches only a hang
    assert_all_gone(pids=run.pids, pgids=run.pids)


@pytest.mark.parametrize("policy, code, starts, status", [
    ("on-failure", 1, 3, 1),
    ("on-failure", 0, 1, 0),
    ("always", 0, 3, 0),
    ("never", 4, 1, 1),
])
def test_restart_policy(tmp_path, policy, code, starts, status):
    path = write(tmp_path, f"""
        [[process]]
        name = "flaky"
        command = {toml_command(PY, "-c", f"print('run'); raise SystemExit({code})")}
        restart = "{policy}"
        max_restarts = 2
        restart_delay = 0.05
    """)
    run = Running(load_launch_file(path))
    assert run.join() == status  # required: stops everything once it is given up on
    assert run.sink.lines.count("[flaky] run") == starts
    assert len(run.launcher.started) == starts
    assert run.launcher.returncodes["flaky"] == [code] * starts


def test_optional_failure_is_reported_and_others_keep_running(tmp_path):
    path = write(tmp_path, f"""
        [[process]]
        name = "crasher"
        required = false
        command = {toml_command(PY, "-c", "raise SystemExit(5)")}
        [[process]]
        name = "steady"
        command = {toml_command(PY, "-c", SLEEPER)}
    """)
    run = Running(load_launch_file(path), duration=0.8)
    assert run.join() == 1  # it ran to the end, but a process failed on its own
    assert run.elapsed >= 0.8
    assert run.launcher.returncodes["crasher"] == [5]
    assert len(run.launcher.returncodes["steady"]) == 1  # stopped by us, once
    assert_all_gone(pids=run.pids, pgids=run.pids)


def test_output_is_prefixed_and_logged(tmp_path):
    talk = ("import sys; print('hello'); print('oops', file=sys.stderr); "
            "print(sys.argv[1]); sys.stdout.write('tail')")
    path = write(tmp_path, f"""
        [launch]
        log_dir = "logs"
        [[process]]
        name = "talker"
        command = {toml_command(PY, "-c", talk, "${LAUNCH_DIR}")}
    """)
    run = Running(load_launch_file(path))
    assert run.join() == 0  # a required process that finished with 0 ends the launch
    lines = run.sink.lines
    for expected in ("[talker] hello", "[talker] oops", f"[talker] {tmp_path.resolve()}",
                     "[talker] tail"):
        assert expected in lines
    assert not any("\x1b" in line for line in lines)  # no colour when not a TTY
    logged = (tmp_path / "logs" / "talker.log").read_text().splitlines()
    assert sorted(logged) == sorted(["hello", "oops", str(tmp_path.resolve()), "tail"])


def test_programs_next_to_the_interpreter_are_found(tmp_path, monkeypatch):
    # `.venv/bin/trajlib launch` without an activated venv must still find `trajlib`.
    monkeypatch.setenv("PATH", str(tmp_path / "empty"))
    program = Path(PY).name
    path = write(tmp_path, f"""
        [[process]]
        name = "venv"
        command = ["{program}", "-c", "print('found')"]
    """)
    spec = load_launch_file(path)
    check_launch(spec)
    run = Running(spec)
    assert run.join() == 0
    assert "[venv] found" in run.sink.lines


# --------------------------------------------------------------------------- command line


def test_main_config_error_exits_2_with_one_line(tmp_path, capsys):
    path = write(tmp_path, '[[process]]\nname = "sim"\ncommand = ["x"]\nrestart = "maybe"\n')
    assert main([str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "restart" in err[0] and str(path) in err[0]


def test_main_missing_program_exits_2_before_anything_starts(tmp_path, capsys):
    path = write(tmp_path, f"""
        [[process]]
        name = "first"
        command = {toml_command(PY, "-c", "open('started', 'w')")}
        [[process]]
        name = "second"
        command = ["trajlib-no-such-program"]
    """)
    assert main([str(path), "--duration", "1"]) == 2
    assert "not found" in capsys.readouterr().err
    assert not (tmp_path / "started").exists()


def test_main_only_env_and_duration(tmp_path, capsys):
    show = "import os, time; print('greeting', os.environ['GREETING']); time.sleep(60)"
    path = write(tmp_path, f"""
        [[process]]
        name = "a"
        command = {toml_command(PY, "-c", SLEEPER)}
        [[process]]
        name = "b"
        command = {toml_command(PY, "-c", show)}
        env = {{ GREETING = "from file" }}
    """)
    assert main([str(path), "--only", "b", "--env", "GREETING=from cli", "--duration", "0.5"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert "[b] greeting from cli" in out
    assert not any(line.startswith("[a]") for line in out)


def test_cli_sigint_stops_all_children(tmp_path):
    path = write(tmp_path, f"""
        [launch]
        stop_timeout = 0.3
        [[process]]
        name = "parent"
        command = {toml_command(PY, "-c", PARENT)}
        [[process]]
        name = "sleeper"
        command = {toml_command(PY, "-c", SLEEPER)}
    """)
    cli = subprocess.Popen([PY, "-m", "tools.launch", str(path)], cwd=ROOT,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines: queue.Queue[str] = queue.Queue()
    threading.Thread(target=lambda: [lines.put(x.rstrip("\n")) for x in cli.stdout],
                     daemon=True).start()
    pids: dict[str, list[int]] = {}
    try:
        end = time.monotonic() + 10
        while len(pids) < 2 and time.monotonic() < end:
            try:
                line = lines.get(timeout=0.1)
            except queue.Empty:
                continue
            if m := re.match(r"^\[parent\] pids (\d+) (\d+)$", line):
                pids["parent"] = [int(m[1]), int(m[2])]
            elif m := re.match(r"^\[sleeper\] up (\d+)$", line):
                pids["sleeper"] = [int(m[1])]
        assert len(pids) == 2, f"children did not report: {pids}"
        cli.send_signal(signal.SIGINT)
        assert cli.wait(timeout=10) == 0
    finally:
        if cli.poll() is None:
            cli.kill()
            cli.wait()
    err = cli.stderr.read()
    assert "started parent pid" in err and "received SIGINT" in err
    everything = [p for group in pids.values() for p in group]
    assert_all_gone(pids=everything, pgids=[pids["parent"][0], pids["sleeper"][0]])
