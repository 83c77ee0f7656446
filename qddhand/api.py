"""The public Python API of qddhand: write a node, declare its messages, run it in the graph.

One import gives everything a node needs; it is what the built-in services use (their
nodes subclass the same :class:`Node`, read the same :class:`Tick`, declare the same
:class:`Input` streams and message classes). A node::

    from qddhand.api import Node, messages, message, field, Float, FINGER, TICK, T_NS

    @message("slip_estimate", version=1)
    class SlipEstimate:
        '''Per finger: how fast the fingertip slides, from the encoders.'''
        tick: int = field(TICK)
        t_ns: int = field(T_NS)
        finger: int = field(FINGER, "finger index")
        slip_rad_s: float = field(Float(1e9), "joint speed under load")

    class SlipDetector(Node):
        period_ticks = 10  # 100 Hz at the 1 ms tick
        def __init__(self, ctx):
            self.inputs = (ctx.input("enc", "finger/*/encoder", messages.EncoderReading,
                                     every=10),)
            self.out = ctx.publisher("slip/estimate", SlipEstimate)
        def step(self, tick):
            for e in tick.fresh.get("enc", ()):
                self.out.put(SlipEstimate(tick=tick.k, t_ns=tick.t_ns, finger=e.finger,
                                          slip_rad_s=abs(e.velocity_rad_s[0])))
            return "running"

Run it with ``qddhand node path/to/file.py:SlipDetector``, declared in the graph by a
compose overlay (docs/tutorials/write-a-node.md).

What is public and stable (semantic versioning from 1.0; until then a change is in
CHANGELOG.md): every name in ``__all__`` and its documented attributes; the ``x-qddhand``
block of compose files (:mod:`qddhand.services.shell.graph`); the wire contract's keys and message
types (:mod:`qddhand.proto.messages`, schema versions on every message); the pure hand model
:mod:`hand_model` (kinematics, differential, encoder, gravity, impedance laws: what a
controller computes with). Everything else (module layout under ``services``,
``recorder``, ``proto``) is internal and may move.
"""

from __future__ import annotations

from qddhand.proto import messages
from qddhand.proto.errors import ProtoError
from qddhand.proto.fields import Array, Bool, Float, Int, Nested, Str, StrMap, vec
from qddhand.proto.message import T_NS, TICK, field, message, record
from qddhand.proto.messages import FINGER, FINGER_OR_NONE, MAX_FINGERS, EventKind, Status
from qddhand.services.errors import ConfigError, ServiceError
from qddhand.services.shell.context import NodeContext
from qddhand.services.shell.node import Input, Node, Tick
from qddhand.services.shell.node_runner import load_node_class

__all__ = [
    "FINGER",
    "FINGER_OR_NONE",
    "MAX_FINGERS",
    "TICK",
    "T_NS",
    "Array",
    "Bool",
    "ConfigError",
    "EventKind",
    "Float",
    "Input",
    "Int",
    "Nested",
    "Node",
    "NodeContext",
    "ProtoError",
    "ServiceError",
    "Status",
    "Str",
    "StrMap",
    "Tick",
    "field",
    "load_node_class",
    "message",
    "messages",
    "record",
    "vec",
]
