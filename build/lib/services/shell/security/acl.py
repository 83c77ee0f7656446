"""Who may do what on the bus in the secured profile: one table, turned into Zenoh's ACL.

Default deny. Every known identity may *read* (a per-hand identity: its own hand only):
declare subscribers, receive publications, watch liveliness tokens. *Writing* is granted
per identity, on key suffixes under
``hand/*/`` (any hand id), or, for a router serving the hands ``hands`` (per-hand
identities), under ``hand/ID/`` of the identity's own hand only:

- every service: its own ``health/NAME`` and liveliness token ``alive/NAME``;
- ``coordinator``: torque commands, its state and events; it serves the ``control``
  queryable;
- ``physics``: rotor states, ground truth and the verdict;
- ``focN``: finger N's encoder readings (with the applied torques; both keys) and events
  (watchdog trips);
- ``recorder``: nothing more;
- ``router``: the identity of a linked router (``--router-links``; Zenoh checks router
  links as it checks clients and has no subject for "a router"): its own health and token
  and every other identity's rights, on the same keys; with ``hands``, its reading too on
  those hands only. Each router checks its own clients, and trusts a linked one to forward
  only what it admitted (docs/design.md §10: what a stolen router key can do);
- ``viewer`` (``qddhand view``, the live Foxglove bridge): reads only; it publishes nothing,
  not even health or a token, and sends no query;
- ``operator`` (the CLI: ``qddhand run``'s follower, ``status``, ``health``, ``control``):
  queries the ``control`` queryable, publishes nothing.

An identity is a certificate's common name (mutual TLS) or a user name (user/password).
A session that authenticates as anything else matches no subject and is denied everything.

Per-hand identities (:func:`identities` with ``hands``): every service of a hand's copy but
the router is ``NAME.ID`` (``coordinator.h1``), with NAME's rights on ``hand/ID/`` only; the
router, ``viewer`` and ``operator`` stay one identity each, their rights on every served hand.
The boards follow the hand's finger count: ``foc0`` .. ``focN-1``.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

from hand_model.params import MAX_FINGERS
from proto import keys

OPERATOR = "operator"
VIEWER = "viewer"
ROUTER = "router"
#: with user/password authentication, the subject of a router this one dialled: TLS
#: checked its certificate (the project CA, the dialled name), it sent no password
DIALLED_ROUTER = "router_dialled"


def services(n_fingers: int = MAX_FINGERS) -> tuple[str, ...]:
    """The services of compose.yaml for an ``n_fingers`` hand, its optional ones included (a
    test keeps the two equal)."""
    return (ROUTER, "recorder", "physics", *keys.foc_services(n_fingers), "coordinator", VIEWER)


#: every service name a hand may have (the most fingers); with the operator, every identity
#: of a one-identity-per-service stack
SERVICES = services()
IDENTITIES = (*SERVICES, OPERATOR)
_ANY_HAND = "*"


def scoped(name: str, hand_id: str) -> str:
    """The identity of service ``name`` of hand ``hand_id`` (``coordinator.h1``)."""
    return f"{name}.{hand_id}"


def identities(n_fingers: int, hands: Sequence[str] = ()) -> tuple[str, ...]:
    """The ACL's subjects: one identity per service and the operator; with ``hands``, the
    router, ``NAME.ID`` for every other service of each hand, the viewer and the operator."""
    if not hands:
        return (*services(n_fingers), OPERATOR)
    per_hand = [scoped(s, h) for h in hands for s in services(n_fingers) if s != ROUTER]
    return (ROUTER, *per_hand, VIEWER, OPERATOR)


# publications beyond the own health, as key suffixes under hand/*/
_PUBLISHES: dict[str, tuple[str, ...]] = {
    "coordinator": ("finger/*/command", "coordinator/state", "event/coordinator"),
    "physics": ("rotor", "truth", "verdict"),
}
_SERVES = {"coordinator": ("control",)}  # queryables: declare, receive queries, reply
_QUERIES = {OPERATOR: ("control",)}  # queries sent, replies received
_READ_ONLY = (OPERATOR, VIEWER)  # no health, no token, no publication
# what reading is: subscribing, watching tokens (ingress), receiving what they match (egress)
_READ_IN = ("declare_subscriber", "declare_liveliness_subscriber", "liveliness_query")
_READ_OUT = ("put", "declare_subscriber", "liveliness_token", "declare_liveliness_subscriber")


def service_of(identity: str) -> tuple[str, str]:
    """(service, hand id) of an identity; the hand id is "" for one valid on every hand."""
    name, _, hand_id = identity.partition(".")
    return name, hand_id


def publishes(identity: str) -> tuple[str, ...]:
    """Key suffixes (under ``hand/ID/``) that ``identity`` may publish on."""
    name = service_of(identity)[0]
    if name in _READ_ONLY:
        return ()
    own = (f"health/{name}",)
    n = keys.foc_finger(name)
    if n is not None:
        enc = f"finger/{n}/encoder"
        return (*own, enc, f"{enc}/between", f"event/{name}")
    return own + _PUBLISHES.get(name, ())


def _keys(suffixes: Iterable[str], hand_ids: Sequence[str]) -> list[str]:
    return [f"{keys.ROOT}/{h}/{s}" for h in hand_ids for s in suffixes]


def _rule(rid: str, messages: list[str], flows: list[str], key_exprs: list[str]) -> dict:
    return {
        "id": rid,
        "messages": messages,
        "flows": flows,
        "permission": "allow",
        "key_exprs": key_exprs,
    }


def access_control(identities: Iterable[str], by: str, hands: Sequence[str] = ()) -> dict:
    """Zenoh's ``access_control`` section; ``by``: ``cert_common_names`` or ``usernames``;
    ``hands``: the served hands, each per-hand identity's rights on its own hand only (an
    identity of no hand: on each of them), else every identity's on any hand. The router
    identity gets, beyond its own, the rights of every other one (a linked router forwards
    what they sent to it)."""
    rules: list[dict] = []
    read: dict[str, list[str]] = {}  # hand id ("" all) -> its two read rules

    def reads(hand_id: str) -> list[str]:
        if hand_id not in read:
            sfx = f"_{hand_id}" if hand_id else ""
            space = [f"{keys.ROOT}/{hand_id}/**" if hand_id else f"{keys.ROOT}/**"]
            rules.append(_rule(f"read_in{sfx}", list(_READ_IN), ["ingress"], space))
            rules.append(_rule(f"read_out{sfx}", list(_READ_OUT), ["egress"], space))
            read[hand_id] = [f"read_in{sfx}", f"read_out{sfx}"]
        return read[hand_id]

    subjects, rights, beyond_reading = [], {}, {}
    for ident in identities:
        name, own_hand = service_of(ident)
        where = [own_hand] if own_hand else list(hands) or [_ANY_HAND]
        mine: list[str] = []
        pub = publishes(ident)
        if pub:
            rules.append(_rule(f"pub_{ident}", ["put"], ["ingress"], _keys(pub, where)))
            alive = _keys([f"alive/{name}"], where)
            rules.append(_rule(f"alive_{ident}", ["liveliness_token"], ["ingress"], alive))
            mine += [f"pub_{ident}", f"alive_{ident}"]
        if name in _SERVES:
            served = _keys(_SERVES[name], where)
            rules.append(
                _rule(f"serve_{ident}", ["declare_queryable", "reply"], ["ingress"], served)
            )
            rules.append(_rule(f"serve_{ident}_q", ["query"], ["egress"], served))
            mine += [f"serve_{ident}", f"serve_{ident}_q"]
        if name in _QUERIES:
            asked = _keys(_QUERIES[name], where)
            rules.append(_rule(f"query_{ident}", ["query"], ["ingress"], asked))
            rules.append(
                _rule(f"query_{ident}_r", ["reply", "declare_queryable"], ["egress"], asked)
            )
            mine += [f"query_{ident}", f"query_{ident}_r"]
        subjects.append({"id": ident, by: [ident]})
        read_hands = list(hands) if name == ROUTER and hands else [own_hand]
        rights[ident] = [r for h in read_hands for r in reads(h)] + mine
        beyond_reading[ident] = mine
    who = {i: [i] for i in rights}
    if ROUTER in rights:  # a linked router: what the clients of its own router may do
        rights[ROUTER] += [r for i, mine in beyond_reading.items() if i != ROUTER for r in mine]
        if by != "cert_common_names":  # a dialled router shows its certificate, no password
            subjects.append({"id": DIALLED_ROUTER, "cert_common_names": [ROUTER]})
            who[ROUTER].append(DIALLED_ROUTER)
    policies = [{"id": f"policy_{i}", "rules": r, "subjects": who[i]} for i, r in rights.items()]
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }
