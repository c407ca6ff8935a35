"""Exception types of the shared core.

Each names what was wrong and, where it helps, what to do about it. Process shells
catch TrajlibError at the top level and exit with its message instead of a traceback.
"""


class TrajlibError(Exception):
    """Base of every error trajlib raises on purpose."""


class ConfigError(TrajlibError):
    """A configuration or launch file is missing, malformed or has an unknown key."""


class TerrainError(TrajlibError):
    """A height map is malformed (NaN, wrong shape, non-increasing axis) or unknown."""


class LibraryError(TrajlibError):
    """A step-library file is truncated, of another version or inconsistent."""


class KinematicsError(TrajlibError):
    """An IK target is out of reach or needs joint angles outside the limits."""


class FrameError(TrajlibError, ValueError):
    """A frame cannot be formed from the data given (a degenerate stance, a zero quaternion)."""
