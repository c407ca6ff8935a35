"""Shared fixtures: each test that talks over a transport gets its own port."""

import os
from pathlib import Path

import pytest
from common.bus import free_udp_port

REPO = Path(__file__).resolve().parents[1]
SHARED_TERRAIN = REPO.parent / "shared" / "terrain" / "littledog"



@pytest.fixture
def lcm_url():
    """A private LCM URL (own multicast port, ttl 0), also exported to child processes."""
    url = f"udpm://239.255.76.67:{free_udp_port()}?ttl=0"
    old = os.environ.get("LCM_DEFAULT_URL")
    os.environ["LCM_DEFAULT_URL"] = url
    yield url
    if old is None:
        os.environ.pop("LCM_DEFAULT_URL", None)
    else:
        os.environ["LCM_DEFAULT_URL"] = old


@pytest.fixture
def can_port():
    """A private python-can udp_multicast port."""
    return free_udp_port()


@pytest.fixture
def shared_terrain():
    if not SHARED_TERRAIN.is_dir():
        pytest.skip("real LittleDog boards not present (../shared/terrain)")
    return SHARED_TERRAIN


@pytest.fixture
def maybe_shared_terrain():
    """The real boards' folder, or None (tests then use the project's own boards)."""
    return SHARED_TERRAIN if SHARED_TERRAIN.is_dir() else None
