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

from qddhand.proto import keys
from qddhand.services.shell.graph import BUILTIN_TYPES, Graph

OPERATOR = "operator"
VIEWER = "viewer"
ROUTER = "router"
#: with user/password authentication, the subject of a router this one dialled: TLS
#: checked its certificate (the project CA, the dialled name), it sent no password
DIALLED_ROUTER = "router_dialled"


def services(graph: Graph) -> tuple[str, ...]:
    """The identities of a stack of ``graph``: the router, every node, the viewer."""
    return (ROUTER, *graph.nodes, *([VIEWER] * (VIEWER not in graph.nodes)))


_ANY_HAND = "*"


def scoped(name: str, hand_id: str) -> str:
    """The identity of service ``name`` of hand ``hand_id`` (``coordinator.h1``)."""
    return f"{name}.{hand_id}"


def identities(graph: Graph, hands: Sequence[str] = ()) -> tuple[str, ...]:
    """The ACL's subjects: one identity per service of ``graph`` and the operator; with
    ``hands``, the router, ``NAME.ID`` for every other service of each hand, the viewer and
    the operator."""
    if not hands:
        return (*services(graph), OPERATOR)
    names = [s for s in services(graph) if s != ROUTER]
    per_hand = [scoped(s, h) for h in hands for s in names]
    return (ROUTER, *per_hand, VIEWER, OPERATOR)


_READ_ONLY = (OPERATOR, VIEWER)  # no health, no token, no publication
# what reading is: subscribing, watching tokens (ingress), receiving what they match (egress)
_READ_IN = ("declare_subscriber", "declare_liveliness_subscriber", "liveliness_query")
_READ_OUT = ("put", "declare_subscriber", "liveliness_token", "declare_liveliness_subscriber")


def service_of(identity: str) -> tuple[str, str]:
    """(service, hand id) of an identity; the hand id is "" for one valid on every hand."""
    name, _, hand_id = identity.partition(".")
    return name, hand_id


def publishes(identity: str, graph: Graph) -> tuple[str, ...]:
    """Key suffixes (under ``hand/ID/``) that ``identity`` may publish on: a node's
    outputs, health and events (:meth:`Graph.publishes`), the router's own health; none for
    a read-only tool."""
    name = service_of(identity)[0]
    if name in _READ_ONLY or (name in graph.nodes and not graph.nodes[name].health):
        return ()
    if name not in graph.nodes:
        return (f"health/{name}",)
    return graph.publishes(name)


def _user_outputs(name: str, graph: Graph) -> tuple[str, ...]:
    """The schema queryables of node ``name``'s outputs of user types (keys.schema)."""
    node = graph.nodes.get(name)
    if node is None:
        return ()
    return tuple(f"{keys.SCHEMA}/{o.key}" for o in node.outputs if o.type not in BUILTIN_TYPES)


def _serves(name: str, graph: Graph) -> tuple[str, ...]:
    """Queryables ``name`` declares and answers: a node's ``serves`` and the schemas of
    its outputs of user types."""
    node = graph.nodes.get(name)
    return (*node.serves, *_user_outputs(name, graph)) if node is not None else ()


def _queries(name: str, graph: Graph) -> tuple[str, ...]:
    """What ``name`` may query: the operator, every queryable of the graph; a reader of
    every stream (a recorder, the viewer), the user types' schemas."""
    if name == OPERATOR:
        return tuple(dict.fromkeys(s for n in graph.nodes.values() for s in n.serves))
    node = graph.nodes.get(name)
    if name == VIEWER or (node is not None and node.records):
        return (f"{keys.SCHEMA}/**",)
    return ()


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


def access_control(
    identities: Iterable[str], by: str, graph: Graph, hands: Sequence[str] = ()
) -> dict:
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
        pub = publishes(ident, graph)
        if pub:
            rules.append(_rule(f"pub_{ident}", ["put"], ["ingress"], _keys(pub, where)))
            alive = _keys([f"alive/{name}"], where)
            rules.append(_rule(f"alive_{ident}", ["liveliness_token"], ["ingress"], alive))
            mine += [f"pub_{ident}", f"alive_{ident}"]
        if _serves(name, graph):
            served = _keys(_serves(name, graph), where)
            rules.append(
                _rule(f"serve_{ident}", ["declare_queryable", "reply"], ["ingress"], served)
            )
            rules.append(_rule(f"serve_{ident}_q", ["query"], ["egress"], served))
            mine += [f"serve_{ident}", f"serve_{ident}_q"]
        if _queries(name, graph):
            asked = _keys(_queries(name, graph), where)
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
