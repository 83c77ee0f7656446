"""Fixtures for multi-process tests: real router and services on loopback, one hand id and
port per test, and a check that no process of the test is left behind, pass or fail. The
helpers they use are in helpers.py."""

from __future__ import annotations

import uuid
from pathlib import Path

import pytest
from helpers import left_behind, recorded_run

from qddhand.launcher import free_port


@pytest.fixture
def hand_id() -> str:
    """A hand id of its own, and afterwards: no process with it may remain."""
    hid = "t" + uuid.uuid4().hex[:10]
    yield hid
    # services stop by themselves within a moment of losing their launcher; give them 3 s
    left = left_behind([hid])
    assert not left, f"processes left behind: {left}"


@pytest.fixture
def port() -> int:
    return free_port()


@pytest.fixture(scope="session")
def press_recording(tmp_path_factory) -> Path:
    """A real recording of the press scenario, made once per test worker."""
    return recorded_run("press", tmp_path_factory.mktemp("press"))


@pytest.fixture(scope="session")
def credentials(tmp_path_factory):
    """Secured-profile credentials of every identity, plus ``guest``: signed by the project
    CA but in no ACL subject."""
    from qddhand.certs import init_certs
    from qddhand.services.shell.security.profile import every_identity

    d = tmp_path_factory.mktemp("certs")
    init_certs(d, (*every_identity(), "guest"))
    return d


@pytest.fixture(scope="session")
def foreign(tmp_path_factory):
    """Credentials with the same identity names, signed by another CA."""
    from qddhand.certs import init_certs
    from qddhand.services.shell.security.profile import every_identity

    d = tmp_path_factory.mktemp("foreign")
    init_certs(d, every_identity())
    return d
