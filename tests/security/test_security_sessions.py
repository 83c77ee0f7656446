"""A real secured router: who can open a session, and the one-line errors of those who can't."""

from __future__ import annotations

import shutil

import pytest
from helpers import qddhand, standalone_router

from qddhand.services.errors import ConfigError
from qddhand.services.shell.bus import open_session
from qddhand.services.shell.config import resolve


def _cfg(port: int, certs, auth: str, **env):
    return resolve(
        "operator",
        env={
            "QDD_PROFILE": "secure",
            "QDD_CERTS": str(certs),
            "QDD_AUTH": auth,
            "QDD_CONNECT": f"tcp/127.0.0.1:{port}",
            "QDD_CONNECT_TIMEOUT_S": "1",
            **env,
        },
    )


@pytest.fixture(scope="module", params=["mtls", "userpass"])
def secured(request, credentials, tmp_path_factory):
    """A secured router per authentication method; yields (port, auth, its log)."""
    log = tmp_path_factory.mktemp(f"router-{request.param}") / "router.log"
    env = {"QDD_PROFILE": "secure", "QDD_CERTS": str(credentials), "QDD_AUTH": request.param}
    with standalone_router(log, env=env) as port:
        yield port, request.param, log


def test_the_right_credentials_open_a_session(secured, credentials):
    port, auth, _ = secured
    for ident in ("operator", "guest"):  # guest: authenticated, but in no ACL subject
        with open_session(_cfg(port, credentials, auth, QDD_IDENTITY=ident)):
            pass


def test_an_open_client_cannot_open_a_session(secured):
    port, _, _ = secured
    cfg = resolve("operator", env={"QDD_CONNECT": f"tcp/127.0.0.1:{port}"})
    cfg = cfg.__class__(**{**cfg.to_dict(), "connect_timeout_s": 1.0})
    with pytest.raises(ConfigError, match="cannot reach a Zenoh router"):
        open_session(cfg)


def test_no_client_credentials_cannot_open_a_session(secured, credentials):
    port, auth, log = secured
    other = "userpass" if auth == "mtls" else "mtls"  # TLS, but not the router's method
    with pytest.raises(ConfigError, match="refused or did not answer a secured session"):
        open_session(_cfg(port, credentials, other))
    if auth == "mtls":
        assert "peer sent no certificates" in log.read_text()


def test_a_certificate_of_another_ca_cannot_open_a_session(secured, foreign):
    port, auth, log = secured
    with pytest.raises(ConfigError, match=r"operator's (certificate|password) in .*foreign"):
        open_session(_cfg(port, foreign, auth))
    text = log.read_text()  # either side may be the first to refuse the other's certificate
    assert "invalid peer certificate" in text or "received fatal alert" in text


@pytest.mark.parametrize("secured", ["userpass"], indirect=True)
def test_a_wrong_password_cannot_open_a_session(secured, credentials, tmp_path):
    port, auth, _ = secured
    wrong = tmp_path / "wrong"
    shutil.copytree(credentials, wrong)
    (wrong / "operator.password").write_text("not-the-password")
    with pytest.raises(ConfigError, match="operator's password"):
        open_session(_cfg(port, wrong, auth))


def test_the_cli_says_it_in_one_line(secured, foreign):
    port, auth, _ = secured
    p = qddhand(
        "status",
        "--once",
        "--profile",
        "secure",
        "--certs",
        str(foreign),
        "--auth",
        auth,
        "--connect",
        f"tcp/127.0.0.1:{port}",
        env={"QDD_CONNECT_TIMEOUT_S": "1"},
    )
    out, _ = p.communicate(timeout=30)
    assert p.returncode == 2, out
    assert out.startswith("error: cannot reach a Zenoh router at tls/127.0.0.1:"), out
    assert "Traceback" not in out and len(out.strip().splitlines()) == 1, out
