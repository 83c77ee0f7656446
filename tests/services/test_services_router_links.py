"""Router-to-router links (``--router-links``), secured ones with the access control across
them (each router checks its own clients, a linked router forwards theirs: docs/design.md
§10), the deployment's router files (docs/deploy/*.json5) and the delay relay's schedule
(services/router/delay_proxy.py)."""

from __future__ import annotations

import contextlib
import json
import random
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import zenoh
from helpers import (
    REPO,
    acl_decisions,
    acl_denied,
    board_reading,
    client,
    secure_client,
    standalone_router,
    wait_for,
)

from qddhand.certs import init_certs
from qddhand.proto import keys
from qddhand.proto import messages as m
from qddhand.services.errors import ConfigError
from qddhand.services.router.delay_proxy import ReleaseSchedule
from qddhand.services.shell.bus import zenoh_config
from qddhand.services.shell.config import resolve
from qddhand.services.shell.security import acl
from qddhand.services.shell.topology import service_graph

DEPLOY = sorted((REPO / "docs" / "deploy").glob("*.json5"))


def router_conf(env: dict) -> zenoh.Config:
    return zenoh_config(resolve("router", env=env), router=True)


def get(conf: zenoh.Config, key: str):
    return json.loads(conf.get_json(key))


def test_router_links_become_the_routers_connect_endpoints():
    links = "tcp/10.0.0.1:7447,tcp/10.0.0.2:7447"
    conf = router_conf({"QDD_ROUTER_LINKS": links})
    assert get(conf, "connect/endpoints") == links.split(",")
    assert get(conf, "listen/endpoints") == ["tcp/127.0.0.1:7447"]
    assert get(router_conf({}), "connect/endpoints") == []
    with pytest.raises(ConfigError, match="router_links from environment QDD_ROUTER_LINKS"):
        resolve("router", env={"QDD_ROUTER_LINKS": "10.0.0.1:7447"})


def test_secure_router_links_are_tls_as_the_router(credentials):
    env = {"QDD_PROFILE": "secure", "QDD_CERTS": str(credentials)}
    conf = router_conf({**env, "QDD_ROUTER_LINKS": "tcp/10.0.0.1:7447"})
    assert get(conf, "connect/endpoints") == ["tls/10.0.0.1:7447"]
    tls = get(conf, "transport/link/tls")
    assert Path(tls["connect_certificate"]).name == "router.crt"
    assert Path(tls["connect_private_key"]).name == "router.key"
    user = router_conf({**env, "QDD_AUTH": "userpass", "QDD_ROUTER_LINKS": "tcp/10.0.0.1:7447"})
    assert get(user, "transport/auth/usrpwd/user") == "router"


@pytest.mark.stack
def test_two_linked_routers_carry_a_stream_between_their_clients(tmp_path):
    """A client of router b publishes; a client of router a, which b links to, receives."""
    with standalone_router(tmp_path / "a.log") as a:
        link = f"tcp/127.0.0.1:{a}"
        with standalone_router(tmp_path / "b.log", "--router-links", link) as b:
            got: list[bytes] = []
            with client(a) as sa, client(b) as sb:
                sa.declare_subscriber("hand/hl/probe", lambda s: got.append(s.payload.to_bytes()))
                pub = sb.declare_publisher("hand/hl/probe")

                def arrived() -> bool:
                    pub.put(b"over the link")
                    return bool(got)

                wait_for(arrived, 10, "a message from b's client at a's")
    assert got[0] == b"over the link"
    assert f"links={link}" in (tmp_path / "b.log").read_text()


def router_health_heard(a_port: int, env: dict, hand_id: str, timeout_s: float) -> bool:
    """Whether an operator session of router a hears router b's health (hand ``hand_id``)."""
    got: list[m.Health] = []
    with secure_client(a_port, env) as s:
        key = keys.health(hand_id, "router")
        s.declare_subscriber(key, lambda x: got.append(m.Health.decode(x.payload.to_bytes())))
        try:
            wait_for(lambda: got, timeout_s, "router b's health")
        except AssertionError:
            return False
    return True


@pytest.mark.stack
def test_secure_routers_link_over_mutual_tls_and_refuse_another_ca(tmp_path, credentials, foreign):
    """The secure profile across hosts: router b's link to router a is TLS with the router
    certificate; a's ACL lets b's own health through. A router with another CA's
    certificates cannot link: nothing of it arrives."""
    env = {"QDD_PROFILE": "secure", "QDD_CERTS": str(credentials)}
    with standalone_router(tmp_path / "a.log", env=env) as a:
        link = ("--router-links", f"tcp/127.0.0.1:{a}")
        b_env = {**env, "QDD_HAND_ID": "hb"}
        with standalone_router(tmp_path / "b.log", *link, env=b_env):
            assert router_health_heard(a, env, "hb", 10)
        bad = {**b_env, "QDD_CERTS": str(foreign), "QDD_HAND_ID": "hx"}
        with standalone_router(tmp_path / "x.log", *link, env=bad):
            assert not router_health_heard(a, env, "hx", 3)
    assert "CertCommonName(router)+Transport(Tls)" in (tmp_path / "a.log").read_text()


@contextlib.contextmanager
def linked_secure_routers(tmp_path: Path, env: dict, b_env: dict | None = None):
    """Secured routers a and b, b linked to a (``b_env``: b's environment, else ``env``);
    yields their ports. Their logs: ``tmp_path``/a.log, b.log."""
    with standalone_router(tmp_path / "a.log", env=env) as a:
        link = ("--router-links", f"tcp/127.0.0.1:{a}")
        with standalone_router(tmp_path / "b.log", *link, env=b_env or env) as b:
            yield a, b


def heard_ticks(session: zenoh.Session, hand_id: str) -> list[int]:
    """The ticks of the torque commands ``session`` receives for ``hand_id``'s finger 0, as
    they arrive."""
    ticks: list[int] = []
    key = keys.command(hand_id, 0)
    session.declare_subscriber(
        key, lambda s: ticks.append(m.TorqueCommand.decode(s.payload.to_bytes()).tick)
    )
    return ticks


def commander(session: zenoh.Session, hand_id: str, declared: bool = True):
    """A function that publishes, from ``session``, the torque command of a tick to
    ``hand_id``'s finger 0: with a declared publisher, as the coordinator does (it sends only
    once its router declared a subscriber), else with ``Session.put`` (it always sends)."""
    key, cc = keys.command(hand_id, 0), zenoh.CongestionControl.BLOCK
    put = session.declare_publisher(key, congestion_control=cc).put if declared else None

    def send(tick: int) -> None:
        cmd = m.TorqueCommand(tick, tick * 1_000_000, 0, (0.2, -0.2), True).encode()
        if put:
            put(cmd)
        else:
            session.put(key, cmd, congestion_control=cc)

    return send


N_COMMANDS = 200


def command_over_the_link(send, heard: list[int], what: str) -> None:
    """Tick 0 until the first arrives (the link and the subscription are up), then ticks 1 ..
    N_COMMANDS; waits for the last of them."""
    wait_for(lambda: send(0) or heard, 10, f"a first command {what}")
    for tick in range(1, N_COMMANDS + 1):
        send(tick)
    wait_for(lambda: heard[-1] == N_COMMANDS, 10, f"the last command {what}")


@pytest.mark.stack
@pytest.mark.parametrize("auth", ["mtls", "userpass"])
def test_a_coordinator_behind_one_secure_router_commands_boards_behind_the_other(
    tmp_path, credentials, auth
):
    """The secure profile across hosts: a coordinator, client of router b, commands a board,
    client of router a, and serves ``control`` to an operator, client of a. b checks the
    coordinator; a trusts b's link (the router identity) to forward it: every command
    arrives, in order, the query is answered, and a denies nothing."""
    env = {
        "QDD_PROFILE": "secure",
        "QDD_CERTS": str(credentials),
        "QDD_AUTH": auth,
        "QDD_HAND_ID": "hl",
    }
    with (
        linked_secure_routers(tmp_path, env) as (a, b),
        secure_client(a, env, "foc0") as board,
        secure_client(b, env, "coordinator") as co,
        secure_client(a, env, "operator") as op,
    ):
        heard = heard_ticks(board, "hl")
        command_over_the_link(commander(co, "hl"), heard, "at the board")
        control = keys.control("hl")
        co.declare_queryable(control, lambda q: q.reply(control, b"answer"))

        def answered() -> bool:
            return any(r.ok is not None for r in op.get(control, payload=b"ask", timeout=1))

        wait_for(answered, 10, "the coordinator behind b to answer control")
    assert [t for t in heard if t] == list(range(1, N_COMMANDS + 1))
    cmd = keys.command("hl", 0)
    a, b = acl_decisions(tmp_path / "a.log"), acl_decisions(tmp_path / "b.log")
    assert a[("router", "authorized", "Put (ingress)", cmd)] == len(heard)  # b's link
    assert b[("coordinator", "authorized", "Put (ingress)", cmd)] >= len(heard)  # b's client
    assert a[("router", "authorized", "Reply (ingress)", keys.control("hl"))] >= 1
    assert acl_denied(tmp_path / "a.log") == set()


@pytest.mark.stack
def test_per_hand_rights_are_enforced_by_the_router_of_the_sender(tmp_path):
    """acl_hands h0,h1 on both routers: coordinator.h0, client of b, commands hand h0's board
    behind a, but its commands to hand h1 are denied by b (its own router; b's log says so)
    and none reaches hand h1's board."""
    hands = ("h0", "h1")
    certs = tmp_path / "certs"
    init_certs(certs, acl.identities(service_graph("", None, 2), hands))
    env = {"QDD_PROFILE": "secure", "QDD_CERTS": str(certs), "QDD_ACL_HANDS": ",".join(hands)}
    with (
        linked_secure_routers(tmp_path, env) as (a, b),
        secure_client(a, env, "foc0.h0") as board0,
        secure_client(a, env, "foc0.h1") as board1,
        secure_client(b, env, "coordinator.h0") as co,
    ):
        heard0, heard1 = heard_ticks(board0, "h0"), heard_ticks(board1, "h1")
        own, other = commander(co, "h0"), commander(co, "h1", declared=False)

        def both(tick: int) -> None:
            other(tick)
            own(tick)

        command_over_the_link(both, heard0, "at hand h0's board")
    assert [t for t in heard0 if t] == list(range(1, N_COMMANDS + 1))
    assert heard1 == []
    b_denied = acl_denied(tmp_path / "b.log")
    assert b_denied == {("coordinator.h0", "unauthorized", "Put (ingress)", keys.command("h1", 0))}
    assert acl_decisions(tmp_path / "b.log")[b_denied.pop()] >= N_COMMANDS  # each, by b
    assert acl_denied(tmp_path / "a.log") == set()  # none left b


@pytest.mark.stack
def test_a_router_link_with_another_identitys_certificate_is_checked_as_that_identity(
    tmp_path, credentials
):
    """A "router" whose certificate is foc0's (same CA) links to router a: a checks the link
    as foc0. A coordinator behind it commands nothing at a (a's log: foc0 may not), while
    foc0's own stream, the encoder readings, still passes."""
    impostor = tmp_path / "impostor"
    impostor.mkdir(mode=0o700)
    files = {"router.crt": "foc0.crt", "router.key": "foc0.key"}  # its router's "router" key
    files |= {f"{i}{ext}": f"{i}{ext}" for i in ("coordinator", "foc0") for ext in (".crt", ".key")}
    for dst, src in {**files, "ca.crt": "ca.crt"}.items():
        shutil.copy(credentials / src, impostor / dst)
        (impostor / dst).chmod(0o600)
    env = {"QDD_PROFILE": "secure", "QDD_CERTS": str(credentials), "QDD_HAND_ID": "hl"}
    x_env = {**env, "QDD_CERTS": str(impostor)}
    readings: list[int] = []
    with (
        linked_secure_routers(tmp_path, env, x_env) as (a, x),
        secure_client(a, env, "foc0") as board,
        secure_client(a, env, "coordinator") as reader,
        secure_client(x, x_env, "coordinator") as co_x,
        secure_client(x, x_env, "foc0") as board_x,
    ):
        heard = heard_ticks(board, "hl")
        reader.declare_subscriber(keys.encoder("hl", 0), lambda s: readings.append(1))
        reading = board_reading(0, 1).encode()
        put = board_x.put
        wait_for(lambda: put(keys.encoder("hl", 0), reading) or readings, 10, "a reading")
        send = commander(co_x, "hl")
        for tick in range(N_COMMANDS):
            send(tick)
        refused = ("foc0", "unauthorized", "Put (ingress)", keys.command("hl", 0))
        wait_for(lambda: refused in acl_denied(tmp_path / "a.log"), 10, "a to deny foc0 commands")
    assert heard == []  # denied on arrival at a: none was routed to the board
    assert acl_decisions(tmp_path / "a.log")[("foc0", "authorized", *refused[2:])] == 0


@pytest.mark.parametrize("path", DEPLOY, ids=[p.name for p in DEPLOY])
def test_deploy_router_files_are_what_the_documented_command_runs(path):
    """Each file loads, and `qddhand service router --zenoh-config FILE` with the flags its
    header documents listens and links exactly as the file says."""
    assert DEPLOY, "docs/deploy has no router files"
    text = path.read_text()
    flags: dict[str, str] = {}
    for flag, value in re.findall(r"--(connect|router-links) (\S+)", text):
        flags.setdefault(flag, value)  # the command line comes first
    env = {"QDD_ZENOH_CONFIG": str(path), "QDD_CONNECT": flags["connect"]}
    if "router-links" in flags:
        env["QDD_ROUTER_LINKS"] = flags["router-links"]
    built, own = router_conf(env), zenoh.Config.from_file(str(path))
    for key in ("mode", "listen/endpoints", "connect/endpoints", "scouting", "adminspace"):
        assert get(built, key) == get(own, key), key
    assert get(own, "scouting/multicast/enabled") is False


def test_release_schedule_is_fifo_bounded_and_seeded():
    """Every chunk leaves at max(previous release, arrival + delay), delay within 2 ± 0.5
    ms; a burst keeps its order; the same seed gives the same delays."""

    def releases(seed: int, arrivals: list[float]) -> list[float]:
        sched = ReleaseSchedule(0.002, 0.0005, random.Random(seed))
        return [sched.release(t) for t in arrivals]

    arrivals = [i * 1e-4 for i in range(200)] + [0.1 + i * 0.01 for i in range(200)]
    out = releases(3, arrivals)
    assert out == sorted(out)  # FIFO: never reordered
    assert all(r - t >= 0.0015 - 1e-12 for r, t in zip(out, arrivals, strict=True))
    spaced = [r - t for r, t in zip(out[200:], arrivals[200:], strict=True)]
    assert all(0.0015 <= d <= 0.0025 for d in spaced)  # no queue: the drawn delay itself
    assert max(spaced) - min(spaced) > 0.0008  # spread over the range
    assert out == releases(3, arrivals) and out != releases(4, arrivals)


@pytest.mark.parametrize(
    "args",
    [
        ["--listen", "nowhere", "--to", "127.0.0.1:1"],
        ["--to", "127.0.0.1:1"],
        ["--listen", "127.0.0.1:1", "--to", "127.0.0.1:2", "--jitter-ms", "3"],
        ["--listen", "127.0.0.1:1", "--to", "127.0.0.1:2", "--rt-priority", "100"],
    ],
)
def test_delay_proxy_bad_arguments_are_one_error_line(args):
    r = subprocess.run(
        [sys.executable, "-m", "qddhand.services.router.delay_proxy", *args],
        check=False,
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=30,
    )
    assert r.returncode == 2
    assert r.stderr.startswith("error:") and len(r.stderr.splitlines()) == 1, r.stderr
