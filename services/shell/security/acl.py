"""Who may do what on the bus in the secured profile: one table, turned into Zenoh's ACL.

Default deny. Every known identity may *read*: declare subscribers, receive publications,
watch liveliness tokens. *Writing* is granted per identity, on key suffixes under
``hand/*/`` (any hand id):

- every service: its own ``health/NAME`` and liveliness token ``alive/NAME``;
- ``coordinator``: torque commands, its state and events; it serves the ``control``
  queryable;
- ``physics``: rotor states, ground truth and the verdict;
- ``focN``: finger N's encoder readings (with the applied torques; both keys) and events
  (watchdog trips);
- ``recorder``, ``router``: nothing more;
- ``viewer`` (``qddhand view``, the live Foxglove bridge): reads only; it publishes nothing,
  not even health or a token, and sends no query;
- ``operator`` (the CLI: ``qddhand run``'s follower, ``status``, ``health``, ``control``):
  queries the ``control`` queryable, publishes nothing.

An identity is a certificate's common name (mutual TLS) or a user name (user/password).
A session that authenticates as anything else matches no subject and is denied everything.
"""

from __future__ import annotations

from collections.abc import Iterable

from hand_model.params import N_FINGERS
from proto import keys

OPERATOR = "operator"
VIEWER = "viewer"
# the services of compose.yaml, its optional ones included (a test keeps the two equal), and
# the operator
SERVICES = (
    "router",
    "recorder",
    "physics",
    *keys.foc_services(N_FINGERS),
    "coordinator",
    VIEWER,
)
IDENTITIES = (*SERVICES, OPERATOR)
_ANY_HAND = f"{keys.ROOT}/*"

# publications beyond the own health, as key suffixes under hand/*/
_PUBLISHES: dict[str, tuple[str, ...]] = {
    "coordinator": ("finger/*/command", "coordinator/state", "event/coordinator"),
    "physics": ("rotor", "truth", "verdict"),
}
_SERVES = {"coordinator": ("control",)}  # queryables: declare, receive queries, reply
_QUERIES = {OPERATOR: ("control",)}  # queries sent, replies received
_READ_ONLY = (OPERATOR, VIEWER)  # no health, no token, no publication


def publishes(identity: str) -> tuple[str, ...]:
    """Key suffixes (under ``hand/*/``) that ``identity`` may publish on."""
    if identity in _READ_ONLY:
        return ()
    own = (f"health/{identity}",)
    n = keys.foc_finger(identity)
    if n is not None:
        enc = f"finger/{n}/encoder"
        return (*own, enc, f"{enc}/between", f"event/{identity}")
    return own + _PUBLISHES.get(identity, ())


def _keys(suffixes: Iterable[str]) -> list[str]:
    return [f"{_ANY_HAND}/{s}" for s in suffixes]


def _rule(rid: str, messages: list[str], flows: list[str], key_exprs: list[str]) -> dict:
    return {
        "id": rid,
        "messages": messages,
        "flows": flows,
        "permission": "allow",
        "key_exprs": key_exprs,
    }


def access_control(identities: Iterable[str], by: str) -> dict:
    """Zenoh's ``access_control`` section; ``by``: ``cert_common_names`` or ``usernames``."""
    everything = [f"{keys.ROOT}/**"]
    rules = [
        _rule(
            "read_in",
            ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"],
            ["ingress"],
            everything,
        ),
        _rule(
            "read_out",
            ["put", "declare_subscriber", "liveliness_token", "declare_liveliness_subscriber"],
            ["egress"],
            everything,
        ),
    ]
    subjects, policies = [], []
    for ident in identities:
        mine = ["read_in", "read_out"]
        pub = publishes(ident)
        if pub:
            rules.append(_rule(f"pub_{ident}", ["put"], ["ingress"], _keys(pub)))
            rules.append(
                _rule(
                    f"alive_{ident}", ["liveliness_token"], ["ingress"], _keys([f"alive/{ident}"])
                )
            )
            mine += [f"pub_{ident}", f"alive_{ident}"]
        if ident in _SERVES:
            served = _keys(_SERVES[ident])
            rules.append(
                _rule(f"serve_{ident}", ["declare_queryable", "reply"], ["ingress"], served)
            )
            rules.append(_rule(f"serve_{ident}_q", ["query"], ["egress"], served))
            mine += [f"serve_{ident}", f"serve_{ident}_q"]
        if ident in _QUERIES:
            asked = _keys(_QUERIES[ident])
            rules.append(_rule(f"query_{ident}", ["query"], ["ingress"], asked))
            rules.append(
                _rule(f"query_{ident}_r", ["reply", "declare_queryable"], ["egress"], asked)
            )
            mine += [f"query_{ident}", f"query_{ident}_r"]
        subjects.append({"id": ident, by: [ident]})
        policies.append({"id": f"policy_{ident}", "rules": mine, "subjects": [ident]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }
