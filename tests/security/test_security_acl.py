"""The secured profile's pure parts: the ACL table, credentials, settings validation."""

from __future__ import annotations

import stat
import subprocess

import pytest
from cryptography import x509
from helpers import REPO

from proto import keys
from qddhand.certs import init_certs
from qddhand.topology import load_topology
from services.errors import ConfigError
from services.shell.config import resolve
from services.shell.security import acl
from services.shell.security.credentials import loose_files
from services.shell.security.profile import settings, tls_endpoints


def puts_allowed(ac: dict, ident: str) -> set[str]:
    """Key expressions ``ident`` may publish on (put ingress), from the generated ACL."""
    rules = {r["id"]: r for r in ac["rules"]}
    (policy,) = [p for p in ac["policies"] if p["subjects"] == [ident]]
    return {
        k
        for rid in policy["rules"]
        if "put" in rules[rid]["messages"] and "ingress" in rules[rid]["flows"]
        for k in rules[rid]["key_exprs"]
    }


def test_identities_are_the_topology_plus_the_operator():
    assert set(acl.SERVICES) == set(load_topology({}, profiles=("view",)))
    assert acl.IDENTITIES[-1] == "operator"


def test_who_may_publish_what():
    ac = acl.access_control(acl.IDENTITIES, "cert_common_names")
    assert ac["enabled"] and ac["default_permission"] == "deny"
    h = "hand/*"
    assert puts_allowed(ac, "coordinator") == {
        f"{h}/finger/*/command",
        f"{h}/coordinator/state",
        f"{h}/event/coordinator",
        f"{h}/health/coordinator",
    }
    assert puts_allowed(ac, "physics") == {
        f"{h}/rotor",
        f"{h}/truth",
        f"{h}/verdict",
        f"{h}/health/physics",
    }
    for n in (0, 1):
        foc = keys.foc_service(n)
        assert puts_allowed(ac, foc) == {
            f"{h}/finger/{n}/encoder",
            f"{h}/finger/{n}/encoder/between",
            f"{h}/event/{foc}",
            f"{h}/health/{foc}",
        }
    assert puts_allowed(ac, "recorder") == {f"{h}/health/recorder"}
    assert puts_allowed(ac, "operator") == set()
    assert puts_allowed(ac, "viewer") == set()


def test_the_viewer_only_reads():
    """No put, no token, no query, no queryable: only the two read rules every identity has."""
    ac = acl.access_control(acl.IDENTITIES, "cert_common_names")
    (policy,) = [p for p in ac["policies"] if p["subjects"] == ["viewer"]]
    assert policy["rules"] == ["read_in", "read_out"]
    rules = {r["id"]: r for r in ac["rules"]}
    ingress = {
        msg
        for r in policy["rules"]
        if "ingress" in rules[r]["flows"]
        for msg in rules[r]["messages"]
    }
    assert ingress == {"declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"}


def test_only_the_coordinator_serves_and_only_the_operator_queries_control():
    ac = acl.access_control(acl.IDENTITIES, "usernames")
    rules = {r["id"]: r for r in ac["rules"]}
    by_ident = {p["subjects"][0]: p["rules"] for p in ac["policies"]}
    for ident, rids in by_ident.items():
        msgs = {
            (msg, flow) for r in rids for msg in rules[r]["messages"] for flow in rules[r]["flows"]
        }
        assert (("declare_queryable", "ingress") in msgs) == (ident == "coordinator"), ident
        assert (("query", "ingress") in msgs) == (ident == "operator"), ident
    assert all(s == {"id": s["id"], "usernames": [s["id"]]} for s in ac["subjects"])


def test_credentials_layout_and_modes(credentials):
    for ident in (*acl.IDENTITIES, "guest"):
        for ext, mode in ((".key", 0o600), (".password", 0o600), (".crt", 0o644)):
            assert stat.S_IMODE((credentials / f"{ident}{ext}").stat().st_mode) == mode
    assert stat.S_IMODE(credentials.stat().st_mode) == 0o700
    assert stat.S_IMODE((credentials / "users.txt").stat().st_mode) == 0o600
    assert loose_files(credentials) == []
    ca = x509.load_pem_x509_certificate((credentials / "ca.crt").read_bytes())
    leaf = x509.load_pem_x509_certificate((credentials / "foc0.crt").read_bytes())
    leaf.verify_directly_issued_by(ca)
    assert leaf.subject.rfc4514_string() == "CN=foc0"
    users = dict(ln.split(":", 1) for ln in (credentials / "users.txt").read_text().split())
    assert users["foc0"] == (credentials / "foc0.password").read_text()


def test_init_reuses_the_ca_and_adds_only_missing_identities(tmp_path):
    assert init_certs(tmp_path, ["a", "b"]) == ["a", "b"]
    ca = (tmp_path / "ca.crt").read_bytes()
    a_key = (tmp_path / "a.key").read_bytes()
    assert init_certs(tmp_path, ["a", "b", "c"]) == ["c"]
    assert (tmp_path / "ca.crt").read_bytes() == ca
    assert (tmp_path / "a.key").read_bytes() == a_key
    assert init_certs(tmp_path, ["a"], force=True) == ["a"]
    assert (tmp_path / "ca.crt").read_bytes() != ca


def test_credentials_never_reach_git_or_the_image():
    r = subprocess.run(["git", "check-ignore", "-q", "certs/foc0.key"], cwd=REPO, check=False)
    assert r.returncode == 0, "certs/ must be git-ignored"
    ignored = (REPO / ".dockerignore").read_text().split()
    assert {"**/certs", "**/*.key", "**/*.crt"} <= set(ignored)


def _cfg(certs, **env):
    return resolve("foc", env={"QDD_PROFILE": "secure", "QDD_CERTS": str(certs), **env}, finger=0)


def test_settings_of_a_client_and_of_the_router(credentials):
    c = settings(_cfg(credentials), router=False)
    assert c["connect/endpoints"] == ["tls/127.0.0.1:7447"]
    assert c["transport/link/tls"]["connect_certificate"].endswith("foc0.crt")
    assert c["transport/link/tls"]["enable_mtls"] is True
    u = settings(_cfg(credentials, QDD_AUTH="userpass"), router=False)
    assert u["transport/auth/usrpwd/user"] == "foc0"
    assert "connect_certificate" not in u["transport/link/tls"]
    r = settings(_cfg(credentials), router=True)
    assert r["listen/endpoints"] == ["tls/127.0.0.1:7447"]
    assert r["transport/link/tls"]["listen_certificate"].endswith("router.crt")
    assert r["access_control"]["default_permission"] == "deny"


@pytest.mark.parametrize(
    ("env", "match"),
    [
        ({"QDD_MODE": "peer"}, "mode must be client"),
        ({"QDD_CONNECT": "udp/127.0.0.1:7447"}, "not TLS"),
        ({"QDD_IDENTITY": "nobody"}, r"nobody.key is missing.*qddhand certs init"),
    ],
)
def test_bad_secure_settings_are_explained(credentials, env, match):
    with pytest.raises(ConfigError, match=match):
        settings(_cfg(credentials, **env), router=False)


def test_missing_or_loose_credentials_are_explained(tmp_path):
    with pytest.raises(ConfigError, match=r"does not exist.*qddhand certs init"):
        settings(_cfg(tmp_path / "none"), router=False)
    init_certs(tmp_path, ["foc0"])
    (tmp_path / "foc0.key").chmod(0o644)
    with pytest.raises(ConfigError, match=r"foc0.key .*read by other users"):
        settings(_cfg(tmp_path), router=False)


def test_tls_endpoints():
    assert tls_endpoints(("tcp/127.0.0.1:1", "tls/localhost:2", "quic/[::1]:3")) == [
        "tls/127.0.0.1:1",
        "tls/localhost:2",
        "quic/[::1]:3",
    ]
