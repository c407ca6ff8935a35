"""Reasons in EXECUTOR_STATUS that readers of a recording look for.

The executor writes them and log summaries (tools/runlog.py) parse them; both import them
from here, so neither package depends on the other.
"""

TILT_REASON = "tilt"     # how the reason of a tilt e-stop begins
