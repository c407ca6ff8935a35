"""Launch files: TOML in, a validated `LaunchSpec` out (format in docs/launch.md).

A functional core: no processes and no clocks. Errors are ConfigErrors that name the
file, the process and the key.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import os
import re
import shlex
import shutil
import signal
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Mapping, Sequence

from common.config import read_toml
from common.errors import ConfigError

RESTART_POLICIES = ("never", "on-failure", "always")
DEFAULT_STOP_TIMEOUT = 3.0
DEFAULT_RESTART = "never"
DEFAULT_MAX_RESTARTS = 3
DEFAULT_RESTART_DELAY = 0.5
DEFAULT_START_DELAY = 0.0
DEFAULT_STOP_SIGNAL = "SIGINT"
DEFAULT_REQUIRED = True
DEFAULT_CWD = "."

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
    required: bool = DEFAULT_REQUIRED
    restart: str = DEFAULT_RESTART
    max_restarts: int = DEFAULT_MAX_RESTARTS
    restart_delay: float = DEFAULT_RESTART_DELAY
    start_delay: float = DEFAULT_START_DELAY
    stop_signal: signal.Signals = signal.Signals[DEFAULT_STOP_SIGNAL]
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
        data = read_toml(path, "launch file")
    except OSError as e:  # a directory, no permission: read_toml reports only a missing file
        raise ConfigError(f"{path}: cannot read launch file: {e.strerror}") from None
    return parse_launch(data, path, extra_env=extra_env, environ=environ)


@dataclass(frozen=True)
class _LaunchScope:
    """What every process of a file shares: the [launch] settings and the variables."""

    launch_dir: Path
    extra: Mapping[str, str]      # --env, wins over every env table
    env: Mapping[str, str]        # [launch] env
    variables: Mapping[str, str]  # what ${...} sees before a process's own env
    stop_timeout: float

    def process_env(self, own: Mapping[str, str]) -> dict[str, str]:
        return {**self.env, **own, **self.extra, "LAUNCH_DIR": str(self.launch_dir)}


def parse_launch(
    data: Mapping,
    path: str | os.PathLike,
    *,
    extra_env: Mapping[str, str] | None = None,
    environ: Mapping[str, str] | None = None,
) -> LaunchSpec:
    """Validate an already-parsed launch table; `path` locates relative paths and errors."""
    path = Path(path)
    extra = dict(extra_env or {})
    for key in extra:
        if not _ENV_KEY_RE.fullmatch(key):
            raise ConfigError(f"--env {key!r}: not a valid environment variable name")
    _check_keys(data, ("launch", "process"), f"{path}", "top-level key")
    name, scope, log_dir = _parse_launch_table(data.get("launch", {}), path, extra,
                                               os.environ if environ is None else environ)
    entries = data.get("process")
    if entries is None:
        raise ConfigError(f"{path}: no processes: add at least one [[process]] table")
    if not isinstance(entries, list):
        raise ConfigError(f"{path}: 'process' must be an array of tables: write [[process]]")
    processes: list[ProcessSpec] = []
    for index, entry in enumerate(entries, start=1):
        processes.append(_parse_process(entry, path, index, scope, [p.name for p in processes]))
    if not processes:
        raise ConfigError(f"{path}: no processes: add at least one [[process]] table")
    return LaunchSpec(
        path=path,
        name=name,
        processes=tuple(processes),
        stop_timeout=scope.stop_timeout,
        log_dir=Path(os.path.normpath(log_dir)) if log_dir is not None else None,
    )


def _parse_launch_table(launch, path: Path, extra: Mapping[str, str], environ: Mapping[str, str]):
    """The [launch] table: (name, the scope its processes share, log_dir or None)."""
    where = f"{path}: [launch]"
    if not isinstance(launch, dict):
        raise ConfigError(f"{where}: must be a table ([launch])")
    _check_keys(launch, _LAUNCH_KEYS, where, "key")
    launch_dir = path.resolve().parent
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
    return name, _LaunchScope(launch_dir, extra, launch_env, launch_vars, stop_timeout), log_dir


def _parse_process(entry, path: Path, index: int, scope: _LaunchScope,
                   taken: Sequence[str]) -> ProcessSpec:
    """The `index`-th [[process]] table; `taken` are the names of the processes before it."""
    where = f"{path}: process #{index}"
    if not isinstance(entry, dict):
        raise ConfigError(f"{where}: must be a table: write [[process]]")
    if isinstance(entry.get("name"), str) and entry["name"]:
        where = f"{path}: process {entry['name']!r}"
    _check_keys(entry, _PROCESS_KEYS, where, "key")
    if "name" not in entry:
        raise ConfigError(f"{where}: missing key 'name'")
    name = _typed(entry, "name", str, where, None)
    if not _NAME_RE.fullmatch(name):
        raise ConfigError(
            f"{where}: key 'name': use letters, digits, '_', '-' and '.' only "
            "(it names the log file and the output prefix)"
        )
    if name in taken:
        raise ConfigError(f"{where}: key 'name': duplicate process name {name!r}")
    if "command" not in entry:
        raise ConfigError(f"{where}: missing key 'command'")
    env = scope.process_env(_env_table(entry, where, scope.variables))
    proc_vars = {**scope.variables, **env}
    command = tuple(_expand(arg, proc_vars, where, "command") for arg in _command(entry, where))
    cwd = scope.launch_dir / _expand(_typed(entry, "cwd", str, where, DEFAULT_CWD), proc_vars, where, "cwd")
    restart = _typed(entry, "restart", str, where, DEFAULT_RESTART)
    if restart not in RESTART_POLICIES:
        raise ConfigError(
            f"{where}: key 'restart': {restart!r} is not one of {', '.join(RESTART_POLICIES)}"
        )
    max_restarts = _typed(entry, "max_restarts", int, where, DEFAULT_MAX_RESTARTS)
    if max_restarts < 0:
        raise ConfigError(f"{where}: key 'max_restarts': must be 0 or more")
    return ProcessSpec(
        name=name,
        command=command,
        env=env,
        cwd=Path(os.path.normpath(cwd)),
        required=_typed(entry, "required", bool, where, DEFAULT_REQUIRED),
        restart=restart,
        max_restarts=max_restarts,
        restart_delay=_seconds(entry, "restart_delay", where, DEFAULT_RESTART_DELAY),
        start_delay=_seconds(entry, "start_delay", where, DEFAULT_START_DELAY),
        stop_signal=_signal(entry, where),
        stop_timeout=_seconds(entry, "stop_timeout", where, scope.stop_timeout),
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
    raw = _typed(table, "stop_signal", str, where, DEFAULT_STOP_SIGNAL)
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
