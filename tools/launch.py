"""The launcher: start a set of processes from a TOML launch file, prefix and collect their
output, restart or stop them by policy, and stop them all cleanly (`trajlib launch FILE`).

Core: `load_launch_file` turns a launch file into a validated `LaunchSpec` (no processes,
no clocks), and `Launcher` runs one. Shell: `main`, which owns argv and the launcher's own
signals. Every child runs in its own process group so that shutdown signals reach its
grandchildren too (a shell wrapper and the lcm-logger it started). The file format and the
behaviour are documented in docs/launch.md.
"""

from __future__ import annotations

import argparse
import dataclasses
import difflib
import logging
import math
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import threading
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Iterable, Mapping, Sequence

from common.errors import ConfigError

log = logging.getLogger(__name__)

RESTART_POLICIES = ("never", "on-failure", "always")
DEFAULT_STOP_TIMEOUT = 3.0
# How often the launcher looks at its children; bounds its reaction time, not the output.
POLL_INTERVAL = 0.02
# After SIGKILL a process can still linger in uninterruptible sleep; do not wait forever.
KILL_GRACE = 2.0

_NAME_RE = re.compile(r"[A-Za-z0-9_.-]+")
_ENV_KEY_RE = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
# ${NAME}, ${NAME:-default}; $${...} is a literal ${...}.
_VAR_RE = re.compile(r"\$(\$?)\{([^}]*)\}")


@dataclass(frozen=True)
class ProcessSpec:
    """One `[[process]]` entry, validated, with variables expanded and paths absolute."""

    name: str
    command: tuple[str, ...]
    env: Mapping[str, str]  # laid over the launcher's own environment when it starts
    cwd: Path
    required: bool = True
    restart: str = "never"
    max_restarts: int = 3
    restart_delay: float = 0.5
    start_delay: float = 0.0
    stop_signal: signal.Signals = signal.SIGINT
    stop_timeout: float = DEFAULT_STOP_TIMEOUT

    @property
    def stop_signals(self) -> tuple[signal.Signals, ...]:
        """The shutdown escalation: stop_signal, then SIGTERM, then SIGKILL."""
        seq: list[signal.Signals] = []
        for sig in (self.stop_signal, signal.SIGTERM, signal.SIGKILL):
            if sig not in seq:
                seq.append(sig)
            if sig == signal.SIGKILL:
                break
        return tuple(seq)


@dataclass(frozen=True)
class LaunchSpec:
    """A whole launch file: the processes in start order and the global settings."""

    path: Path
    name: str
    processes: tuple[ProcessSpec, ...]
    stop_timeout: float = DEFAULT_STOP_TIMEOUT
    log_dir: Path | None = None

    def process(self, name: str) -> ProcessSpec:
        for proc in self.processes:
            if proc.name == name:
                return proc
        raise KeyError(name)

    def only(self, names: Iterable[str]) -> LaunchSpec:
        """The same launch restricted to `names` (file order kept), as for `--only`."""
        wanted = list(dict.fromkeys(names))
        known = [p.name for p in self.processes]
        for name in wanted:
            if name not in known:
                raise ConfigError(
                    f"{self.path}: --only {name}: no such process (known: {', '.join(known)})"
                )
        kept = tuple(p for p in self.processes if p.name in wanted)
        return dataclasses.replace(self, processes=kept)


# --------------------------------------------------------------------------- parsing

_LAUNCH_KEYS = ("name", "env", "stop_timeout", "log_dir")
_PROCESS_KEYS = (
    "name", "command", "env", "cwd", "required", "restart", "max_restarts",
    "restart_delay", "start_delay", "stop_signal", "stop_timeout",
)


def load_launch_file(
    path: str | os.PathLike,
    *,
    extra_env: Mapping[str, str] | None = None,
    environ: Mapping[str, str] | None = None,
) -> LaunchSpec:
    """Read and validate a launch file. Raises ConfigError naming the file, process and key.

    `extra_env` (from `--env`) is added to every process's environment and wins over the
    file; `environ` (default: os.environ) is what `${VAR}` falls back to.
    """
    path = Path(path)
    try:
        with open(path, "rb") as f:
            data = tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such launch file") from None
    except OSError as e:
        raise ConfigError(f"{path}: cannot read launch file: {e.strerror}") from None
    except UnicodeDecodeError as e:
        raise ConfigError(f"{path}: not valid UTF-8: {e}") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML: {e}") from None
    return parse_launch(data, path, extra_env=extra_env, environ=environ)


def parse_launch(
    data: Mapping,
    path: str | os.PathLike,
    *,
    extra_env: Mapping[str, str] | None = None,
    environ: Mapping[str, str] | None = None,
) -> LaunchSpec:
    """Validate an already-parsed launch table; `path` locates relative paths and errors."""
    path = Path(path)
    launch_dir = path.resolve().parent
    environ = os.environ if environ is None else environ
    extra = dict(extra_env or {})
    for key in extra:
        if not _ENV_KEY_RE.fullmatch(key):
            raise ConfigError(f"--env {key!r}: not a valid environment variable name")

    _check_keys(data, ("launch", "process"), f"{path}", "top-level key")

    # [launch]
    where = f"{path}: [launch]"
    launch = data.get("launch", {})
    if not isinstance(launch, dict):
        raise ConfigError(f"{where}: must be a table ([launch])")
    _check_keys(launch, _LAUNCH_KEYS, where, "key")
    name = _typed(launch, "name", str, where, path.stem)
    stop_timeout = _seconds(launch, "stop_timeout", where, DEFAULT_STOP_TIMEOUT)

    # Variables seen by ${...}: the environment, then --env, and LAUNCH_DIR, which nothing
    # overrides; each env table then adds its own, in order.
    base_vars = {**environ, **extra, "LAUNCH_DIR": str(launch_dir)}
    launch_env = _env_table(launch, where, base_vars)
    launch_vars = {**base_vars, **launch_env, **extra, "LAUNCH_DIR": str(launch_dir)}

    log_dir = None
    if "log_dir" in launch:
        raw = _typed(launch, "log_dir", str, where, None)
        log_dir = launch_dir / _expand(raw, launch_vars, where, "log_dir")

    # [[process]]
    entries = data.get("process")
    if entries is None:
        raise ConfigError(f"{path}: no processes: add at least one [[process]] table")
    if not isinstance(entries, list):
        raise ConfigError(f"{path}: 'process' must be an array of tables: write [[process]]")
    processes: list[ProcessSpec] = []
    seen: set[str] = set()
    for index, entry in enumerate(entries, start=1):
        where = f"{path}: process #{index}"
        if not isinstance(entry, dict):
            raise ConfigError(f"{where}: must be a table: write [[process]]")
        if isinstance(entry.get("name"), str) and entry["name"]:
            where = f"{path}: process {entry['name']!r}"
        _check_keys(entry, _PROCESS_KEYS, where, "key")
        if "name" not in entry:
            raise ConfigError(f"{where}: missing key 'name'")
        proc_name = _typed(entry, "name", str, where, None)
        if not _NAME_RE.fullmatch(proc_name):
            raise ConfigError(
                f"{where}: key 'name': use letters, digits, '_', '-' and '.' only "
                "(it names the log file and the output prefix)"
            )
        if proc_name in seen:
            raise ConfigError(f"{where}: key 'name': duplicate process name {proc_name!r}")
        seen.add(proc_name)
        if "command" not in entry:
            raise ConfigError(f"{where}: missing key 'command'")

        own_env = _env_table(entry, where, launch_vars)
        env = {**launch_env, **own_env, **extra, "LAUNCH_DIR": str(launch_dir)}
        proc_vars = {**launch_vars, **env}
        command = tuple(
            _expand(arg, proc_vars, where, "command") for arg in _command(entry, where)
        )
        cwd_raw = _typed(entry, "cwd", str, where, ".")
        cwd = launch_dir / _expand(cwd_raw, proc_vars, where, "cwd")

        restart = _typed(entry, "restart", str, where, "never")
        if restart not in RESTART_POLICIES:
            raise ConfigError(
                f"{where}: key 'restart': {restart!r} is not one of "
                f"{', '.join(RESTART_POLICIES)}"
            )
        max_restarts = _typed(entry, "max_restarts", int, where, 3)
        if max_restarts < 0:
            raise ConfigError(f"{where}: key 'max_restarts': must be 0 or more")

        processes.append(
            ProcessSpec(
                name=proc_name,
                command=command,
                env=env,
                cwd=Path(os.path.normpath(cwd)),
                required=_typed(entry, "required", bool, where, True),
                restart=restart,
                max_restarts=max_restarts,
                restart_delay=_seconds(entry, "restart_delay", where, 0.5),
                start_delay=_seconds(entry, "start_delay", where, 0.0),
                stop_signal=_signal(entry, where),
                stop_timeout=_seconds(entry, "stop_timeout", where, stop_timeout),
            )
        )
    if not processes:
        raise ConfigError(f"{path}: no processes: add at least one [[process]] table")
    return LaunchSpec(
        path=path,
        name=name,
        processes=tuple(processes),
        stop_timeout=stop_timeout,
        log_dir=Path(os.path.normpath(log_dir)) if log_dir is not None else None,
    )


def check_launch(spec: LaunchSpec) -> None:
    """Check what can be checked on this machine before anything starts: each working
    directory exists and each program can be found. Raises ConfigError."""
    for proc in spec.processes:
        where = f"{spec.path}: process {proc.name!r}"
        if not proc.cwd.is_dir():
            raise ConfigError(f"{where}: key 'cwd': {proc.cwd} is not a directory")
        program = proc.command[0]
        if "/" in program:
            target = proc.cwd / program
            if not (target.is_file() and os.access(target, os.X_OK)):
                raise ConfigError(f"{where}: key 'command': {target} is not an executable file")
        else:
            search = proc.env.get("PATH", base_environment()["PATH"])
            if shutil.which(program, path=search) is None:
                raise ConfigError(f"{where}: key 'command': {program!r} not found on PATH")


def base_environment() -> dict[str, str]:
    """The environment every child starts from, before its launch-file env.

    The directory of the launcher's own interpreter (the project's .venv/bin) goes on the
    end of PATH, so that `trajlib ...` and the venv's tools are found even when the venv is
    not activated, as when running `.venv/bin/trajlib launch FILE`.
    """
    env = dict(os.environ)
    env.setdefault("PYTHONUNBUFFERED", "1")  # lines should come out as they happen
    own_bin = os.path.dirname(sys.executable)
    path = env.get("PATH", os.defpath)
    if own_bin and own_bin not in path.split(os.pathsep):
        env["PATH"] = path + os.pathsep + own_bin if path else own_bin
    return env


def _check_keys(table: Mapping, known: Sequence[str], where: str, what: str) -> None:
    for key in table:
        if key not in known:
            close = difflib.get_close_matches(key, known, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else f" (known: {', '.join(known)})"
            raise ConfigError(f"{where}: unknown {what} {key!r}{hint}")


_TYPE_NAMES = {str: "a string", bool: "true or false", int: "an integer"}


def _typed(table: Mapping, key: str, kind: type, where: str, default):
    if key not in table:
        return default
    value = table[key]
    # bool is an int in Python, not in TOML.
    if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
        raise ConfigError(
            f"{where}: key {key!r}: must be {_TYPE_NAMES[kind]}, not {value!r}"
        )
    return value


def _seconds(table: Mapping, key: str, where: str, default: float) -> float:
    if key not in table:
        return default
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{where}: key {key!r}: must be a number of seconds, not {value!r}")
    if not math.isfinite(value) or value < 0:
        raise ConfigError(f"{where}: key {key!r}: must be a finite number >= 0, not {value!r}")
    return float(value)


def _signal(table: Mapping, where: str) -> signal.Signals:
    raw = _typed(table, "stop_signal", str, where, "SIGINT")
    name = raw.upper()
    if not name.startswith("SIG"):
        name = "SIG" + name
    try:
        return signal.Signals[name]
    except KeyError:
        raise ConfigError(
            f"{where}: key 'stop_signal': unknown signal {raw!r} (e.g. SIGINT, SIGTERM)"
        ) from None


def _command(table: Mapping, where: str) -> list[str]:
    value = table["command"]
    if isinstance(value, str):
        try:
            args = shlex.split(value)
        except ValueError as e:
            raise ConfigError(f"{where}: key 'command': cannot split {value!r}: {e}") from None
    elif isinstance(value, list):
        for arg in value:
            if not isinstance(arg, str):
                raise ConfigError(
                    f"{where}: key 'command': every argument must be a string, not {arg!r}"
                )
        args = list(value)
    else:
        raise ConfigError(
            f"{where}: key 'command': must be a list of strings or a string, not {value!r}"
        )
    if not args or not args[0]:
        raise ConfigError(f"{where}: key 'command': is empty")
    return args


def _env_table(table: Mapping, where: str, variables: Mapping[str, str]) -> dict[str, str]:
    """An `env = {...}` table, values expanded; later keys see earlier ones."""
    raw = table.get("env", {})
    if not isinstance(raw, dict):
        raise ConfigError(f"{where}: key 'env': must be a table like {{ KEY = \"value\" }}")
    scope = dict(variables)
    env: dict[str, str] = {}
    for key, value in raw.items():
        if not _ENV_KEY_RE.fullmatch(key):
            raise ConfigError(f"{where}: key 'env.{key}': not a valid environment variable name")
        if isinstance(value, bool) or not isinstance(value, (str, int, float)):
            raise ConfigError(f"{where}: key 'env.{key}': must be a string, not {value!r}")
        text = _expand(str(value), scope, where, f"env.{key}")
        env[key] = scope[key] = text
    return env


def _expand(text: str, variables: Mapping[str, str], where: str, key: str) -> str:
    def substitute(match: re.Match) -> str:
        if match.group(1):
            return "${" + match.group(2) + "}"
        body = match.group(2)
        name, sep, default = body.partition(":-")
        if not _ENV_KEY_RE.fullmatch(name):
            raise ConfigError(f"{where}: key {key!r}: bad variable reference ${{{body}}}")
        value = variables.get(name)
        if value is None or (sep and value == ""):
            if sep:
                return default
            raise ConfigError(
                f"{where}: key {key!r}: ${{{name}}} is not set (set it in the environment, "
                f"in an env table, with --env {name}=..., or write ${{{name}:-default}})"
            )
        return value

    return _VAR_RE.sub(substitute, text)


# --------------------------------------------------------------------------- processes


def describe_status(returncode: int) -> str:
    """'exited with 1' or 'was killed by SIGSEGV', for a Popen return code."""
    if returncode >= 0:
        return f"exited with {returncode}"
    try:
        return f"was killed by {signal.Signals(-returncode).name}"
    except ValueError:
        return f"was killed by signal {-returncode}"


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
    for entry in os.scandir("/proc"):
        if not entry.name.isdigit():
            continue
        try:
            with open(f"/proc/{entry.name}/stat", "rb") as f:
                stat = f.read()
        except OSError:
            continue
        # "pid (comm) state ppid pgrp ..."; comm may contain spaces and parentheses.
        fields = stat[stat.rfind(b")") + 2:].split()
        if len(fields) >= 3 and int(fields[2]) == pgid and fields[0] not in (b"Z", b"X"):
            return True
    return False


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


# --------------------------------------------------------------------------- shell


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="trajlib launch",
        description=(
            "Start the processes of a launch file (TOML, see docs/launch.md), print their "
            "output as '[name] line', restart or stop them by policy, and stop them all "
            "cleanly on Ctrl-C, SIGTERM, when a required process exits or after --duration. "
            "Exit status: 0 stopped on request with no failure, 1 a process failed, "
            "2 configuration error."
        ),
    )
    parser.add_argument("file", type=Path, help="launch file, e.g. config/example_launch.toml")
    parser.add_argument("--env", action="append", default=[], metavar="KEY=VALUE",
                        help="add to every process's environment (wins over the file); repeatable")
    parser.add_argument("--only", action="append", default=[], metavar="NAME",
                        help="start only this process; repeatable")
    parser.add_argument("--duration", type=float, metavar="SECONDS",
                        help="stop everything cleanly after this long")
    parser.add_argument("--check", action="store_true",
                        help="validate the file, print what would start, and exit")
    parser.add_argument("-q", "--quiet", action="store_true",
                        help="launcher's own messages: warnings and errors only")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # --help, or a usage error argparse already printed
        return e.code if isinstance(e.code, int) else 2
    if not logging.getLogger().handlers:  # `trajlib` sets logging up; `python -m` does not
        logging.basicConfig(level=logging.INFO, format="[launch] %(message)s", stream=sys.stderr)
    if args.quiet:
        log.setLevel(logging.WARNING)
    try:
        extra_env = {}
        for item in args.env:
            key, sep, value = item.partition("=")
            if not sep or not key:
                raise ConfigError(f"--env {item!r}: write KEY=VALUE")
            extra_env[key] = value
        if args.duration is not None and not (math.isfinite(args.duration) and args.duration >= 0):
            raise ConfigError(f"--duration {args.duration}: must be a number of seconds >= 0")
        spec = load_launch_file(args.file, extra_env=extra_env)
        if args.only:
            spec = spec.only(args.only)
        check_launch(spec)
        if args.check:
            for proc in spec.processes:
                flags = "required" if proc.required else "optional"
                print(f"{proc.name} ({flags}, restart {proc.restart}, in {proc.cwd}): "
                      f"{shlex.join(proc.command)}")
            return 0
        launcher = Launcher(spec)

        def on_signal(signum, _frame):
            launcher.stop(f"received {signal.Signals(signum).name}")

        handled = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
        previous = {sig: signal.signal(sig, on_signal) for sig in handled}
        try:
            return launcher.run(duration=args.duration)
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
    except ConfigError as e:
        print(f"trajlib launch: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
