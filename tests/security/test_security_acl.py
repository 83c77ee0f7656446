"""The secured profile's pure parts: the ACL table, credentials, settings validation."""

from __future__ import annotations

import stat
import subprocess

import pytest
from cryptography import x509
from helpers import REPO

from qddhand.certs import init_certs
from qddhand.hand_model.params import MAX_FINGERS
from qddhand.proto import keys
from qddhand.services.errors import ConfigError
from qddhand.services.shell.config import resolve
from qddhand.services.shell.security import acl
from qddhand.services.shell.security.credentials import loose_files
from qddhand.services.shell.security.profile import every_identity, settings, tls_endpoints
from qddhand.services.shell.topology import load_topology, service_graph


def rights(ac: dict, ident: str) -> set[tuple[str, str, str]]:
    """(message, flow, key expression) that ``ident``'s policy allows."""
    rules = {r["id"]: r for r in ac["rules"]}
    (policy,) = [p for p in ac["policies"] if p["subjects"] == [ident]]
    r = [rules[rid] for rid in policy["rules"]]
    return {(m, f, k) for x in r for m in x["messages"] for f in x["flows"] for k in x["key_exprs"]}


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


def graph(n: int = MAX_FINGERS):
    """compose.yaml's graph for an ``n``-finger hand, the viewer's profile included."""
    return service_graph("", ("view",), n)


IDENTITIES = every_identity()


def router_graph(n: int):
    """The graph a router of an ``n``-finger hand admits (every profile: the viewer, the
    serial boards)."""
    return service_graph("", None, n)


@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_identities_are_the_topology_plus_the_operator(n):
    assert set(acl.services(graph(n))) == set(load_topology({}, profiles=("view",), fingers=n))
    assert acl.identities(graph(n)) == (*acl.services(graph(n)), "operator")
    # what certs init makes: every identity of any hand, every profile's (the serial boards')
    assert acl.identities(service_graph("", None, MAX_FINGERS)) == IDENTITIES
    boards = {f"board{f}" for f in range(MAX_FINGERS)}
    assert set(acl.identities(graph())) == set(IDENTITIES) - boards
    # per hand: a hand's copy NAME-ID of the topology is the identity NAME.ID
    hands = ("h0", "h1")
    topo = load_topology({}, profiles=("view",), fingers=n, hands=hands)
    per_hand = {".".join(name.split("-", 1)) for name in topo if name != "router"}
    assert set(acl.identities(graph(n), hands)) == {"router", *per_hand, "viewer", "operator"}


def test_per_hand_identities_write_on_their_own_hand_only():
    hands = ("h0", "h1")
    ac = acl.access_control(acl.identities(graph(3), hands), "cert_common_names", graph(3), hands)
    assert puts_allowed(ac, "coordinator.h0") == {
        "hand/h0/finger/*/command",
        "hand/h0/coordinator/state",
        "hand/h0/event/coordinator",
        "hand/h0/health/coordinator",
    }
    assert puts_allowed(ac, "foc2.h1") == {
        "hand/h1/finger/2/encoder",
        "hand/h1/finger/2/encoder/between",
        "hand/h1/event/foc2",
        "hand/h1/health/foc2",
    }
    assert {"hand/h0/health/router", "hand/h1/health/router"} <= puts_allowed(ac, "router")
    subjects = {s["id"] for s in ac["subjects"]}
    assert "foc3.h0" not in subjects  # a three-finger hand's boards only
    assert not subjects & {"coordinator", "physics", "foc0"}  # no identity of every hand
    rules = {r["id"]: r for r in ac["rules"]}
    by_ident = {p["subjects"][0]: p["rules"] for p in ac["policies"]}

    def keys_of(ident, message, flow):
        return {
            k
            for r in by_ident[ident]
            if message in rules[r]["messages"] and flow in rules[r]["flows"]
            for k in rules[r]["key_exprs"]
        }

    assert keys_of("recorder.h1", "declare_subscriber", "ingress") == {"hand/h1/**"}
    assert keys_of("recorder.h1", "put", "egress") == {"hand/h1/**"}  # hears its hand only
    assert keys_of("coordinator.h1", "liveliness_token", "ingress") == {"hand/h1/alive/coordinator"}
    assert keys_of("coordinator.h1", "declare_queryable", "ingress") == {"hand/h1/control"}
    assert keys_of("operator", "query", "ingress") == {"hand/h0/control", "hand/h1/control"}
    assert keys_of("viewer", "declare_subscriber", "ingress") == {"hand/**"}


def test_who_may_publish_what():
    ac = acl.access_control(IDENTITIES, "cert_common_names", graph())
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
        f"{h}/event/physics",  # a board's torque expired (docs/design.md §8)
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
    assert puts_allowed(ac, "recorder") == {f"{h}/health/recorder", f"{h}/event/recorder"}
    assert puts_allowed(ac, "operator") == set()
    assert puts_allowed(ac, "viewer") == set()


def test_the_viewer_only_reads():
    """No put, no token, no queryable: the two read rules every identity has, and the
    queries a reader makes for the user types' schemas (keys.schema)."""
    ac = acl.access_control(IDENTITIES, "cert_common_names", graph())
    (policy,) = [p for p in ac["policies"] if p["subjects"] == ["viewer"]]
    assert policy["rules"] == ["read_in", "read_out", "query_viewer", "query_viewer_r"]
    rules = {r["id"]: r for r in ac["rules"]}
    assert rules["query_viewer"]["key_exprs"] == ["hand/*/@schema/**"]
    assert rules["query_viewer"]["messages"] == ["query"]
    policy["rules"] = policy["rules"][:2]
    rules = {r["id"]: r for r in ac["rules"]}
    ingress = {
        msg
        for r in policy["rules"]
        if "ingress" in rules[r]["flows"]
        for msg in rules[r]["messages"]
    }
    assert ingress == {"declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"}


@pytest.mark.parametrize("hands", [(), ("h0", "h1")])
def test_a_linked_router_may_forward_what_the_clients_may_send_and_receive(hands):
    """The router identity (a linked router) has every right of every other identity of
    the router, on the same keys, on the served hands only (the viewer's and operator's
    reading of hand/** too), and its own health and token: its own router checks its
    clients, the far router trusts the link."""
    idents = acl.identities(graph(2), hands)
    ac = acl.access_control(idents, "cert_common_names", graph(2), hands)
    served = [f"hand/{h}" for h in hands] or ["hand/*"]
    clients = set().union(*(rights(ac, i) for i in idents if i != "router"))
    own = {(msg, "ingress", f"{h}/{sub}/router") for h in served for msg, sub in OWN}
    forwarded = {r for r in clients if not (hands and r[2] == "hand/**")}
    assert rights(ac, "router") == forwarded | own
    assert ("put", "ingress", f"{served[-1]}/finger/*/command") in forwarded
    assert ("reply", "ingress", f"{served[-1]}/control") in forwarded
    if hands:
        assert {k.split("/")[1] for _, _, k in rights(ac, "router")} == set(hands)


OWN = (("put", "health"), ("liveliness_token", "alive"))  # the router's own, per hand
SERVES = ("coordinator", "router")
# the operator queries control; the readers of every stream ask the user types' schemas
QUERIES = ("operator", "router", "recorder", "viewer")


def test_only_the_coordinator_serves_and_only_the_operator_queries_control():
    """Of the clients; the router identity forwards both over a router link. The readers
    (recorder, viewer) query the user types' schemas only (test_the_viewer_only_reads)."""
    ac = acl.access_control(IDENTITIES, "usernames", graph())
    rules = {r["id"]: r for r in ac["rules"]}
    by_ident = {p["subjects"][0]: p["rules"] for p in ac["policies"]}
    for ident, rids in by_ident.items():
        msgs = {
            (msg, flow) for r in rids for msg in rules[r]["messages"] for flow in rules[r]["flows"]
        }
        assert (("declare_queryable", "ingress") in msgs) == (ident in SERVES), ident
        assert (("query", "ingress") in msgs) == (ident in QUERIES), ident
    *by_name, dialled = ac["subjects"]
    assert all(s == {"id": s["id"], "usernames": [s["id"]]} for s in by_name)
    # a router it dialled sends no password: known by its certificate (CA, dialled name)
    assert dialled == {"id": "router_dialled", "cert_common_names": ["router"]}
    assert [p["subjects"] for p in ac["policies"] if "router_dialled" in p["subjects"]] == [
        ["router", "router_dialled"]
    ]
    mtls = acl.access_control(IDENTITIES, "cert_common_names", graph())["subjects"]
    assert all(s == {"id": s["id"], "cert_common_names": [s["id"]]} for s in mtls)


def test_credentials_layout_and_modes(credentials):
    for ident in (*IDENTITIES, "guest"):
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


def test_the_routers_acl_follows_the_hands_and_their_fingers(credentials):
    r = settings(_cfg(credentials), router=True)["access_control"]
    assert {s["id"] for s in r["subjects"]} == set(
        acl.identities(router_graph(2))
    )  # the paper's hand
    env = {"QDD_PARAMS": "three_finger", "QDD_ACL_HANDS": "h0,h1"}
    r = settings(_cfg(credentials, **env), router=True)["access_control"]
    assert {s["id"] for s in r["subjects"]} == set(acl.identities(router_graph(3), ("h0", "h1")))


def test_a_service_of_a_hand_authenticates_as_its_hands_identity(tmp_path):
    init_certs(tmp_path, ["foc0.h1"])
    env = {"QDD_ACL_HANDS": "h0,h1", "QDD_HAND_ID": "h1"}
    c = settings(_cfg(tmp_path, **env), router=False)
    assert c["transport/link/tls"]["connect_certificate"].endswith("foc0.h1.crt")
    u = settings(_cfg(tmp_path, QDD_AUTH="userpass", **env), router=False)
    assert u["transport/auth/usrpwd/user"] == "foc0.h1"
    with pytest.raises(ConfigError, match=r"hand h2 is not one of acl_hands \(h0,h1\)"):
        settings(_cfg(tmp_path, QDD_ACL_HANDS="h0,h1", QDD_HAND_ID="h2"), router=False)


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
