"""Logging set-up shared by every process: one format, level from TRAJLIB_LOG (default INFO)."""

import logging
import os

FORMAT = "%(asctime)s %(levelname).1s %(name)s: %(message)s"


def setup_logging(default: str = "INFO") -> None:
    """Configure the root logger once (a no-op when the `trajlib` command already did)."""
    if logging.getLogger().handlers:
        return
    level = os.environ.get("TRAJLIB_LOG", default).upper()
    logging.basicConfig(level=getattr(logging, level, logging.INFO), format=FORMAT, datefmt="%H:%M:%S")
