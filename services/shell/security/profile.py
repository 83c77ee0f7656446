"""The secured profile's Zenoh settings for one session, checked before the session opens.

Every link is TLS (a ``tcp/host:port`` endpoint is served as ``tls/host:port``) and every
service is a client of the router: peer-to-peer links would bypass the router's access
control (docs/design.md §9). Authentication is ``mtls`` (the project CA signs one
certificate per identity; the common name is the identity) or ``userpass`` (TLS checks the
router's certificate; the client proves its identity with a user name and password).
The router enforces :func:`qddhand.services.shell.security.acl.access_control`, for the finger
count of its hand parameters and, with ``acl_hands``, per-hand identities (``NAME.ID``).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

from qddhand.hand_model.params import MAX_FINGERS
from qddhand.services.errors import ConfigError
from qddhand.services.shell.graph import Graph
from qddhand.services.shell.params import hand_params
from qddhand.services.shell.security import acl
from qddhand.services.shell.security.credentials import USERS, loose_files
from qddhand.services.shell.topology import service_graph

if TYPE_CHECKING:
    from qddhand.services.shell.config import ServiceConfig

AUTHS = ("mtls", "userpass")
PROFILES = ("open", "secure")
# the router logs each ACL decision (first time per key and identity) at trace level
ROUTER_LOG = "warn,zenoh::net::routing::interceptor::access_control=trace"


def every_service(graph_json: str = "") -> tuple[str, ...]:
    """Every service name of the stack's graph (``QDD_GRAPH``; empty: compose.yaml's, every
    profile, the most fingers), the router and viewer included."""
    return acl.services(service_graph(graph_json, None, MAX_FINGERS))


def every_identity() -> tuple[str, ...]:
    """Every identity of compose.yaml's stack (every profile, the most fingers) and the
    operator's: what ``qddhand certs init`` makes credentials for."""
    return acl.identities(service_graph("", None, MAX_FINGERS))


def _router_graph(cfg: ServiceConfig) -> Graph:
    """The graph whose identities the router's ACL admits: the run's (``QDD_GRAPH``), else
    compose.yaml's for the hand's fingers, every profile (the serial boards, the viewer)."""
    return service_graph(cfg.graph, None, hand_params(cfg).n_fingers)


def identity(cfg: ServiceConfig) -> str:
    """The identity a session authenticates as: configured, else the service (``NAME.ID``
    with ``acl_hands``, the router excepted), else operator."""
    name = cfg.name
    if cfg.identity:
        return cfg.identity
    if name not in every_service(cfg.graph):
        return acl.OPERATOR
    if not cfg.acl_hands or name == acl.ROUTER:
        return name
    if cfg.hand_id not in cfg.acl_hands:
        raise ConfigError(
            f"secure profile: hand {cfg.hand_id} is not one of acl_hands "
            f"({','.join(cfg.acl_hands)}): its identity {name}.{cfg.hand_id} would have no right"
        )
    return acl.scoped(name, cfg.hand_id)


def tls_endpoints(endpoints: tuple[str, ...]) -> list[str]:
    """``tcp/`` endpoints as ``tls/``; anything but TLS or QUIC is a configuration error."""
    out = []
    for e in endpoints:
        proto, _, addr = e.partition("/")
        if proto == "tcp":
            proto = "tls"
        if proto not in ("tls", "quic"):
            raise ConfigError(f"secure profile: endpoint {e} is not TLS (use tls/HOST:PORT)")
        out.append(f"{proto}/{addr}")
    return out


def _need(d: Path, name: str) -> str:
    p = d / name
    if not p.is_file():
        hand_id = acl.service_of(name.rsplit(".", 1)[0])[1]  # a per-hand identity's file
        more = f" --hand-id {hand_id},..." if hand_id else ""
        raise ConfigError(
            f"secure profile: {p} is missing; create the credentials with "
            f"`qddhand certs init {d}{more}` (or pass --certs DIR)"
        )
    return str(p.resolve())


def settings(cfg: ServiceConfig, router: bool) -> dict[str, Any]:
    """Zenoh config paths -> values of the secured profile for one session."""
    d = Path(cfg.certs or "certs")
    auth, ident = cfg.auth, identity(cfg)
    if not d.is_dir():
        raise ConfigError(
            f"secure profile: credentials directory {d} does not exist; "
            f"create it with `qddhand certs init {d}`"
        )
    loose = loose_files(d)
    if loose:
        raise ConfigError(
            f"secure profile: {', '.join(loose)} in {d} can be read by other users; "
            f"chmod 600 them (or `qddhand certs init --force {d}`)"
        )
    if auth not in AUTHS:
        raise ConfigError(f"secure profile: auth must be one of {', '.join(AUTHS)}")
    tls: dict[str, Any] = {"root_ca_certificate": _need(d, "ca.crt")}
    out: dict[str, Any] = {}
    eps = tls_endpoints(cfg.connect)
    if router:
        tls |= {
            "listen_private_key": _need(d, "router.key"),
            "listen_certificate": _need(d, "router.crt"),
            "enable_mtls": auth == "mtls",
        }
        out["listen/endpoints"] = eps
        if auth == "userpass":
            out["transport/auth/usrpwd/dictionary_file"] = _need(d, USERS)
        if cfg.router_links:  # links to other hosts' routers: TLS, as the router identity
            out["connect/endpoints"] = tls_endpoints(cfg.router_links)
            if auth == "mtls":
                tls |= {
                    "connect_private_key": tls["listen_private_key"],
                    "connect_certificate": tls["listen_certificate"],
                }
            else:
                out["transport/auth/usrpwd/user"] = ident
                out["transport/auth/usrpwd/password"] = (
                    Path(_need(d, f"{ident}.password")).read_text().strip()
                )
        by = "cert_common_names" if auth == "mtls" else "usernames"
        graph = _router_graph(cfg)
        subjects = acl.identities(graph, cfg.acl_hands)
        out["access_control"] = acl.access_control(subjects, by, graph, cfg.acl_hands)
    else:
        if cfg.mode != "client":
            raise ConfigError(
                "secure profile: mode must be client (peer-to-peer links would bypass the "
                "router's access control)"
            )
        tls["verify_name_on_connect"] = True
        if auth == "mtls":
            tls |= {
                "enable_mtls": True,  # without it the client does not present its certificate
                "connect_private_key": _need(d, f"{ident}.key"),
                "connect_certificate": _need(d, f"{ident}.crt"),
            }
        else:
            out["transport/auth/usrpwd/user"] = ident
            out["transport/auth/usrpwd/password"] = (
                Path(_need(d, f"{ident}.password")).read_text().strip()
            )
        out["connect/endpoints"] = eps
    out["transport/link/tls"] = tls
    return out


def refused_hint(cfg: ServiceConfig) -> str:
    """What to check when the router refuses a secured session."""
    auth, ident = cfg.auth, identity(cfg)
    cred = "certificate" if auth == "mtls" else "password"
    return (
        f"the router refused or did not answer a secured session as {ident!r}: check that the "
        f"router runs the secure profile with auth {auth} and that {ident}'s {cred} in "
        f"{cfg.certs} comes from the same `qddhand certs init`"
    )


def insert(conf: Any, values: dict[str, Any]) -> None:
    """Apply ``settings()`` to a ``zenoh.Config``."""
    for path, value in values.items():
        conf.insert_json5(path, json.dumps(value))
