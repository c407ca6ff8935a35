"""The process supervisor: runs a `LaunchSpec`, relays its children's output, applies the
restart policies and stops every process group cleanly.

Every child runs in its own process group so that shutdown signals reach its
grandchildren too (a shell wrapper and the lcm-logger it started). Behaviour in
docs/launch.md.
"""

from __future__ import annotations

import logging
import os
import shlex
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import IO, Sequence

from common.errors import ConfigError

from .launchfile import LaunchSpec, ProcessSpec, base_environment

PR_SET_PDEATHSIG = 1            # linux/prctl.h


def _die_with_parent(sig: int):
    """A preexec function: the child gets `sig` (its own stop signal, so a recorder still
    finishes its log) when the launcher dies, even by SIGKILL: no orphan keeps commanding
    the robot. Linux only; elsewhere nothing is set up."""
    if not sys.platform.startswith("linux"):
        return None
    import ctypes
    prctl = ctypes.CDLL(None, use_errno=True).prctl     # looked up here, not in the forked child
    prctl.argtypes = [ctypes.c_int, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong]
    parent = os.getpid()
    signum = int(sig)

    def setup():
        prctl(PR_SET_PDEATHSIG, signum, 0, 0, 0)
        if os.getppid() != parent:          # the launcher died before the prctl took effect
            os._exit(1)
    return setup

# The logger of `trajlib launch`, so that its --quiet applies to the supervisor too.
log = logging.getLogger("tools.launch")

# How often the launcher looks at its children; bounds its reaction time, not the output.
POLL_INTERVAL = 0.02
# After SIGKILL a process can still linger in uninterruptible sleep; do not wait forever.
KILL_GRACE = 2.0


def describe_status(returncode: int) -> str:
    """'exited with 1' or 'was killed by SIGSEGV', for a Popen return code."""
    if returncode >= 0:
        return f"exited with {returncode}"
    try:
        return f"was killed by {signal.Signals(-returncode).name}"
    except ValueError:
        return f"was killed by signal {-returncode}"


def proc_stats():
    """(pid, the fields of /proc/PID/stat after "(comm)": state, ppid, pgrp, ...) of every
    process; comm may contain spaces and parentheses, so the fields start after the last ")"."""
    for entry in os.scandir("/proc"):
        if not entry.name.isdigit():
            continue
        try:
            with open(f"/proc/{entry.name}/stat", "rb") as f:
                stat = f.read()
        except OSError:
            continue
        yield int(entry.name), stat[stat.rfind(b")") + 2:].split()


def group_alive(pgid: int) -> bool:
    """Whether process group `pgid` still has a member that is not a zombie.

    Zombies count as gone: an orphan that init (in a container, often no real init) has
    not reaped yet runs no code and holds no resources worth waiting for.
    """
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    if not os.path.isdir("/proc/self"):
        return True
    return any(len(fields) >= 3 and int(fields[2]) == pgid and fields[0] not in (b"Z", b"X")
               for _, fields in proc_stats())


class _Output:
    """Writes children's lines as `[name] line` to one stream, and each to its log file."""

    _COLOURS = ("36", "33", "35", "32", "34", "91", "96", "93")

    def __init__(self, out: IO[str], colour: bool, names: Sequence[str]):
        self._out = out
        self._lock = threading.Lock()
        self._logs: dict[str, IO[str]] = {}
        self._prefix = {}
        for i, name in enumerate(names):
            if colour:
                code = self._COLOURS[i % len(self._COLOURS)]
                self._prefix[name] = f"\x1b[{code}m[{name}]\x1b[0m"
            else:
                self._prefix[name] = f"[{name}]"

    def open_logs(self, log_dir: Path, names: Sequence[str]) -> None:
        log_dir.mkdir(parents=True, exist_ok=True)
        for name in names:
            self._logs[name] = open(log_dir / f"{name}.log", "w", encoding="utf-8")

    def line(self, name: str, text: str) -> None:
        with self._lock:
            if self._out is not None:
                try:
                    self._out.write(f"{self._prefix[name]} {text}\n")
                    self._out.flush()
                except (OSError, ValueError):
                    # Our own stdout went away (a closed pipe): keep the children running
                    # and the log files written.
                    self._out = None
            log_file = self._logs.get(name)
            if log_file is not None:
                log_file.write(text + "\n")
                log_file.flush()

    def close(self) -> None:
        with self._lock:
            for f in self._logs.values():
                f.close()
            self._logs.clear()


class _GroupStop:
    """Stops one process group: each signal of the escalation in turn, `timeout` apart,
    until neither the leader nor any other member is left."""

    def __init__(self, name: str, pgid: int, popen: subprocess.Popen | None,
                 signals: Sequence[signal.Signals], timeout: float):
        self.name = name
        self.pgid = pgid
        self.popen = popen
        self.signals = tuple(signals)
        self.timeout = timeout
        self.sent: list[signal.Signals] = []
        self.deadline = 0.0
        self.done = False

    def alive(self) -> bool:
        if self.popen is not None and self.popen.poll() is None:
            return True
        return group_alive(self.pgid)

    def advance(self, now: float, hurry: bool = False) -> bool:
        """Send the next signal when due; True once the group is gone (or given up on)."""
        if self.done:
            return True
        if not self.alive():
            self.done = True
            return True
        if self.sent and now < self.deadline and not hurry:
            return False
        if len(self.sent) < len(self.signals):
            sig = self.signals[len(self.sent)]
            if self.sent:
                log.warning("%s still running after %s, sending %s",
                            self.name, self.sent[-1].name, sig.name)
            self.sent.append(sig)
            try:
                os.killpg(self.pgid, sig)
            except ProcessLookupError:
                pass
            except PermissionError as e:
                log.error("%s: cannot signal process group %d: %s", self.name, self.pgid, e)
            wait = self.timeout if sig != signal.SIGKILL else max(self.timeout, KILL_GRACE)
            self.deadline = now + wait
            return False
        log.error("%s: process group %d survived SIGKILL, giving up on it", self.name, self.pgid)
        self.done = True
        return True


class _Child:
    """One process of the launch across its restarts."""

    def __init__(self, spec: ProcessSpec):
        self.spec = spec
        self.popen: subprocess.Popen | None = None
        self.next_start: float | None = None  # monotonic time of the next (re)start
        self.starts = 0
        self.restarts = 0


class Launcher:
    """Runs a LaunchSpec: starts its processes in order, relays their output, applies the
    restart policies, and stops everything on `stop()`, on a required process's exit or
    when the duration is over.

    `started` records (name, pid) of every process started (the pid is also its process
    group id) and `returncodes` each name's exit statuses, for tests and reports.
    """

    def __init__(self, spec: LaunchSpec, out: IO[str] | None = None,
                 colour: bool | None = None):
        self.spec = spec
        out = sys.stdout if out is None else out
        if colour is None:
            colour = _isatty(out) and "NO_COLOR" not in os.environ
        names = [p.name for p in spec.processes]
        self._output = _Output(out, colour, names)
        self._children = [_Child(p) for p in spec.processes]
        self._stop_event = threading.Event()
        self._stop_reason: str | None = None
        self._hurry = 0
        self._failed = False
        self._ran = False
        self._cleanups: list[_GroupStop] = []
        self._threads: list[threading.Thread] = []
        self.started: list[tuple[str, int]] = []
        self.returncodes: dict[str, list[int]] = {name: [] for name in names}

    # -- control

    def stop(self, reason: str = "stop requested") -> None:
        """Ask the launcher to stop everything; safe from signal handlers and threads.
        Asking again while stopping moves every process on to its next signal now."""
        if self._stop_event.is_set():
            self._hurry += 1
            return
        self._stop_reason = reason
        self._stop_event.set()

    @property
    def failed(self) -> bool:
        return self._failed

    def run(self, duration: float | None = None) -> int:
        """Run until stopped; 0 if we stopped it and nothing failed, else 1."""
        if self._ran:
            raise RuntimeError("a Launcher runs once; make a new one")
        self._ran = True
        if self.spec.log_dir is not None:
            try:
                self._output.open_logs(self.spec.log_dir, [c.spec.name for c in self._children])
            except OSError as e:
                raise ConfigError(
                    f"{self.spec.path}: [launch] key 'log_dir': cannot write logs to "
                    f"{self.spec.log_dir}: {e.strerror}"
                ) from None
        begin = time.monotonic()
        deadline = begin + duration if duration is not None else None
        if self._children:
            self._children[0].next_start = begin + self._children[0].spec.start_delay
        try:
            while not self._stop_event.is_set():
                now = time.monotonic()
                if deadline is not None and now >= deadline:
                    self.stop(f"duration of {duration:g} s is over")
                    break
                self._start_due(now)
                self._reap(now)
                self._cleanups = [c for c in self._cleanups if not c.advance(now)]
                if self._stop_event.is_set():
                    break
                if not any(c.popen or c.next_start is not None for c in self._children):
                    if not self._cleanups:
                        self.stop("no process left running")
                        break
                self._stop_event.wait(POLL_INTERVAL)
        finally:
            self._shutdown()
        return 1 if self._failed else 0

    # -- internals

    def _start_due(self, now: float) -> None:
        for index, child in enumerate(self._children):
            if child.next_start is None or now < child.next_start:
                continue
            child.next_start = None
            first = child.starts == 0
            self._spawn(child, now)
            if first and index + 1 < len(self._children):
                following = self._children[index + 1]
                following.next_start = now + following.spec.start_delay

    def _spawn(self, child: _Child, now: float) -> None:
        spec = child.spec
        child.starts += 1
        env = base_environment()
        env.update(spec.env)
        try:
            popen = subprocess.Popen(
                list(spec.command), cwd=spec.cwd, env=env,
                stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                start_new_session=True,  # own process group: signals reach grandchildren
                preexec_fn=_die_with_parent(spec.stop_signal),
            )
        except OSError as e:
            log.error("cannot start %s (%s): %s", spec.name, shlex.join(spec.command), e)
            self._exited(child, 127, now)
            return
        child.popen = popen
        self.started.append((spec.name, popen.pid))
        log.info("started %s pid %d: %s", spec.name, popen.pid, shlex.join(spec.command))
        for stream in (popen.stdout, popen.stderr):
            thread = threading.Thread(
                target=self._pump, args=(spec.name, stream),
                name=f"launch-{spec.name}", daemon=True,
            )
            thread.start()
            self._threads.append(thread)

    def _pump(self, name: str, stream: IO[bytes]) -> None:
        with stream:
            for raw in iter(stream.readline, b""):
                self._output.line(name, raw.decode("utf-8", "replace").rstrip("\r\n"))

    def _reap(self, now: float) -> None:
        for child in self._children:
            if child.popen is None:
                continue
            code = child.popen.poll()
            if code is None:
                continue
            popen, child.popen = child.popen, None
            if group_alive(popen.pid):
                log.info("%s left processes behind in its group, stopping them", child.spec.name)
                self._cleanups.append(
                    _GroupStop(child.spec.name, popen.pid, None,
                               child.spec.stop_signals, child.spec.stop_timeout)
                )
            self._exited(child, code, now)

    def _exited(self, child: _Child, code: int, now: float) -> None:
        """A process ended on its own: record it, then restart it, stop all or report."""
        spec = child.spec
        self.returncodes[spec.name].append(code)
        status = describe_status(code)
        if code != 0:
            self._failed = True
        wants_restart = spec.restart == "always" or (spec.restart == "on-failure" and code != 0)
        if wants_restart and child.restarts < spec.max_restarts:
            child.restarts += 1
            child.next_start = now + spec.restart_delay
            log.warning("%s %s, restarting in %g s (restart %d of %d)", spec.name, status,
                        spec.restart_delay, child.restarts, spec.max_restarts)
            return
        if wants_restart:
            status += f" (giving up after {child.restarts} restart(s))"
        if spec.required:
            level = logging.INFO if code == 0 else logging.ERROR
            log.log(level, "%s %s, stopping all", spec.name, status)
            self.stop(f"required process {spec.name} {status}")
        else:
            level = logging.INFO if code == 0 else logging.WARNING
            log.log(level, "%s %s (not required, the others keep running)", spec.name, status)

    def _shutdown(self) -> None:
        log.info("stopping: %s", self._stop_reason or "stop requested")
        stops = list(self._cleanups)
        self._cleanups = []
        owners: dict[int, _Child] = {}
        for child in self._children:
            child.next_start = None
            if child.popen is not None:
                stop = _GroupStop(child.spec.name, child.popen.pid, child.popen,
                                  child.spec.stop_signals, child.spec.stop_timeout)
                owners[id(stop)] = child
                stops.append(stop)
        hurry_seen = self._hurry
        try:
            while True:
                now = time.monotonic()
                hurry = self._hurry != hurry_seen
                hurry_seen = self._hurry
                pending = []
                for stop in stops:
                    if stop.advance(now, hurry):
                        self._stopped(stop, owners.get(id(stop)))
                    else:
                        pending.append(stop)
                stops = pending
                if not stops:
                    break
                time.sleep(POLL_INTERVAL)
        finally:
            for thread in self._threads:
                # A grandchild that left the group can hold a pipe open; do not hang on it.
                thread.join(timeout=1.0)
            self._output.close()

    def _stopped(self, stop: _GroupStop, child: _Child | None) -> None:
        if child is None or child.popen is None:
            return
        code = child.popen.wait()
        child.popen = None
        self.returncodes[child.spec.name].append(code)
        sent = " -> ".join(s.name for s in stop.sent) or "nothing"
        level = logging.WARNING if signal.SIGKILL in stop.sent else logging.INFO
        log.log(level, "%s stopped: %s (sent %s)", child.spec.name, describe_status(code), sent)


def _isatty(stream: IO) -> bool:
    try:
        return stream.isatty()
    except (AttributeError, ValueError):
        return False
