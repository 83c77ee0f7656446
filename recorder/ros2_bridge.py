"""The live ROS 2 bridge: a node of the graph (``compose.ros2.yaml``, run as ``qddhand node
qddhand.recorder.ros2_bridge:Ros2Bridge``) that speaks rmw_zenoh's wire format
(recorder.ros2_wire) on the stack's own router, so ROS 2 nodes with ``rmw_zenoh_cpp`` see
the hand as a ROS 2 node (docs/how-to/use-with-ros2.md, docs/design.md §6.1).

Node ``qddhand_bridge`` in namespace ``/hand/<id>`` (recorder.ros2_messages):

- publishes, from the encoder readings it reads (at most one per finger and step, every
  ``period_ticks`` = the impedance period: 200 Hz): ``{ns}/joint_states``, ``/tf``,
  ``{ns}/fingerN/tip``, and ``/tf_static`` once a second (volatile, republished: a late
  subscriber has it within a second);
- publishes the hand's verdict and events, as they come, on ``{ns}/verdict`` and
  ``{ns}/event/<source>`` (``std_msgs/msg/String``: the message's wire map in JSON, as the
  export writes them: ros2_messages.as_json); an event topic appears with its source's
  first event; after the last step it waits up to ``verdict_wait_s`` for the verdict
  (physics judges after its last tick);
- subscribes ``{ns}/fingerN/target`` (``geometry_msgs/msg/PointStamped`` in frame ``palm``)
  with any type and hash (rmw_zenoh's key ``<domain>/<topic>/<type>/<hash>``, the last two
  chunks wildcarded), so a sample of another type is seen, not silently missed: each
  target becomes a ``set_target`` ControlRequest checked by the contract's decoder and
  sent to the coordinator's control queryable, as ``qddhand control`` sends one; the
  coordinator's reply is logged. Another type (known to ROS 2 or not), PointStamped of
  another definition (type hash), a payload that does not decode as CDR, a point not in the
  finger's plane or not finite, a frame other than ``palm``, or a request the coordinator
  refuses: refused, counted in the health's ``rejected``, one log line each.

Parameters (``x-qddhand params`` / ``--param``): ``domain_id`` (ROS_DOMAIN_ID, default 0),
``node_name`` (``qddhand_bridge``), ``control_timeout_s`` (3), ``verdict_wait_s`` (2).
"""

from __future__ import annotations

import itertools
import os
import time
from typing import Any

import zenoh

from qddhand.proto import keys
from qddhand.proto import messages as m
from qddhand.proto.errors import ProtoError
from qddhand.recorder import ros2_messages as rm
from qddhand.recorder import ros2_wire as rw
from qddhand.services.shell.node import Node, Tick

STATIC_EVERY_S = 1.0


class _RosPublisher:
    """One rmw_zenoh publisher: its data key, liveliness token and attachment counter."""

    def __init__(
        self, session: zenoh.Session, node: rw.RosNode, entity: int, topic: str, typename: str
    ):
        h = rm.type_hash(typename)
        self.typename = typename
        self.pub = session.declare_publisher(
            rw.topic_key(node.domain, topic, typename, h),
            congestion_control=zenoh.CongestionControl.DROP,  # ROS never stalls the stack
        )
        self.token = session.liveliness().declare_token(
            node.endpoint_token(entity, rw.PUBLISHER, topic, typename, h)
        )
        self.gid = rw.gid(node.zid, entity)
        self.seq = 0

    def put(self, msg: Any) -> None:
        self.seq += 1
        att = rw.attachment(self.seq, time.time_ns(), self.gid)
        self.pub.put(rm.serialize(msg, self.typename), attachment=att)


class Ros2Bridge(Node):
    """See the module docstring."""

    name = "ros2_bridge"

    def __init__(self, ctx: Any) -> None:
        self.ctx, self.log = ctx, ctx.log
        self.period_ticks = ctx.scenario.impedance_every
        self.inputs = (
            ctx.input("enc", "finger/*/encoder", m.EncoderReading, every=self.period_ticks),
        )
        self.hand = rm.HandMapping(ctx.params)  # needs the ros2 extra: fails here without
        for t in (rm.JOINT_STATE, rm.TF_MESSAGE, rm.POINT_STAMPED, rm.STRING):  # codegen, now
            rm.type_hash(t)
            rm.typestore().get_msgdef(t)
        self.ns = rm.namespace(ctx.hand_id)
        self.domain = int(ctx.param("domain_id", int(os.environ.get("ROS_DOMAIN_ID", "0"))))
        self.node_name = ctx.param("node_name", "qddhand_bridge")
        self.timeout_s = ctx.param("control_timeout_s", 3.0)
        self.verdict_wait_s = ctx.param("verdict_wait_s", 2.0)
        self.judged = False  # the verdict relayed
        self.refused = 0
        self.pending: list[tuple[str, Any]] = []  # (what, reply handler) of sent requests
        self.session = ctx.bus.session  # None: a dry build (node_runner.check_node)
        self._static_due = 0.0
        if self.session is not None:
            self._declare(self.session)

    def _declare(self, session: zenoh.Session) -> None:
        self._node = rw.RosNode(self.domain, str(session.zid()), self.ns, self.node_name)
        self._entity = itertools.count(1)
        self._owned: list[Any] = [session.liveliness().declare_token(self._node.token())]
        self._pubs: dict[str, _RosPublisher] = {}
        self.joint_states = self._publisher(f"{self.ns}/joint_states", rm.JOINT_STATE)
        self.tf = self._publisher(rm.TF_TOPIC, rm.TF_MESSAGE)
        self.tf_static = self._publisher(rm.TF_STATIC_TOPIC, rm.TF_MESSAGE)
        self.tips = [
            self._publisher(f"{self.ns}/finger{f}/tip", rm.POINT_STAMPED) for f in self.ctx.fingers
        ]
        self.targets = []
        h = rm.type_hash(rm.POINT_STAMPED)
        for f in self.ctx.fingers:
            topic = f"{self.ns}/finger{f}/target"
            sub = session.declare_subscriber(
                rw.any_type_key(self.domain, topic), zenoh.handlers.RingChannel(64)
            )
            token = self._node.endpoint_token(
                next(self._entity), rw.SUBSCRIPTION, topic, rm.POINT_STAMPED, h
            )
            self._owned += [sub, session.liveliness().declare_token(token)]
            self.targets.append((f, topic, sub))
        hid = self.ctx.hand_id
        self._publisher(rm.ros_name(keys.verdict(hid)), rm.STRING)  # listed from the start
        self.hand_streams = [
            session.declare_subscriber(k, zenoh.handlers.RingChannel(256))
            for k in (keys.verdict(hid), keys.event_all(hid))
        ]
        self._owned += self.hand_streams
        self.log.info("ROS 2 node up", node=f"{self.ns}/{self.node_name}", domain=self.domain)

    def _publisher(self, topic: str, typename: str) -> _RosPublisher:
        """The bridge's ROS publisher of ``topic`` (declared on first use)."""
        pub = self._pubs.get(topic)
        if pub is None:
            pub = self._pubs[topic] = _RosPublisher(
                self.session, self._node, next(self._entity), topic, typename
            )
            self._owned += [pub.pub, pub.token]
        return pub

    # -- the loop -------------------------------------------------------------------------
    def step(self, tick: Tick) -> str:
        if self.session is None:
            return "running"
        newest: dict[int, m.EncoderReading] = {}
        for e in tick.fresh.get("enc", ()):
            newest[e.finger] = e
        stamp_ns = tick.t_ns if self.ctx.clock == "lockstep" else time.time_ns()
        for f, e in sorted(newest.items()):
            self.joint_states.put(self.hand.joint_state(e, stamp_ns))
            self.tf.put(self.hand.tf(e, stamp_ns))
            self.tips[f].put(self.hand.tip(e, stamp_ns))
        now = time.monotonic()
        if now >= self._static_due:
            self._static_due = now + STATIC_EVERY_S
            self.tf_static.put(self.hand.static_tf())
        for f, topic, sub in self.targets:
            while (sample := sub.try_recv()) is not None:
                self._target(f, topic, sample)
        self._replies()
        self._relay()
        return "running"

    def _relay(self) -> None:
        """The verdict and events received so far as ROS messages (never blocks)."""
        for sub in self.hand_streams:
            while (sample := sub.try_recv()) is not None:
                key = str(sample.key_expr)
                try:
                    msg = keys.message_type(key).decode(sample.payload.to_bytes())
                except ProtoError as e:
                    self.ctx.bus.reject(key, e)
                    continue
                topic, text = rm.as_json(key, msg)
                self._publisher(topic, rm.STRING).put(text)
                self.judged = self.judged or isinstance(msg, m.Verdict)

    def _refuse(self, topic: str, why: str) -> None:
        self.refused += 1
        self.ctx.bus.rejected += 1  # the health's rejected count
        self.log.warning(f"refused ROS message on {topic}: {why}", refused=self.refused)

    def _target(self, finger: int, topic: str, sample: Any) -> None:
        try:
            rm.check_type(*rw.key_type(str(sample.key_expr)), rm.POINT_STAMPED)
            msg = rm.deserialize(sample.payload.to_bytes(), rm.POINT_STAMPED)
            x, y = self.hand.target_in_plane(finger, msg)
            req = m.ControlRequest(
                tick=0, t_ns=0, op="set_target", task="", finger=finger, params={"x_m": x, "y_m": y}
            )
            req = m.ControlRequest.decode(req.encode())  # the contract's checks
        except (
            Exception
        ) as e:  # ValueError, ProtoError, rosbags' SerdeError, whatever bad CDR raises
            self._refuse(topic, f"{type(e).__name__}: {e}")
            return
        handle = self.session.get(
            keys.control(self.ctx.hand_id),
            zenoh.handlers.FifoChannel(4),
            payload=req.encode(),
            timeout=self.timeout_s,
        )
        self.pending.append((topic, handle))

    def _replies(self) -> None:
        """The coordinator's answers so far (never blocks)."""
        left = []
        for topic, handle in self.pending:
            try:
                r = handle.try_recv()
            except zenoh.ZError:  # over with no reply
                self._refuse(topic, f"no coordinator answered within {self.timeout_s:g} s")
                continue
            if r is None:
                left.append((topic, handle))
                continue
            try:
                reply = m.ControlReply.decode(r.ok.payload.to_bytes()) if r.ok else None
            except ProtoError as e:
                reply, why = None, f"malformed reply: {e}"
            else:
                why = f"error reply {r.err.payload.to_bytes()[:200]!r}" if r.ok is None else ""
            if reply is None:
                self._refuse(topic, why)
            elif not reply.accepted:
                self._refuse(topic, f"the coordinator refused it: {reply.reason}")
            else:
                self.log.info(f"target from {topic} accepted", detail=reply.reason)
        self.pending = left

    def finish(self, tick: Tick) -> None:
        if self.session is None:
            return
        deadline = time.monotonic() + self.verdict_wait_s * bool(self.ctx.graph.clock)
        self._relay()
        while not self.judged and time.monotonic() < deadline:  # physics judges last
            time.sleep(0.01)
            self._relay()
        for entity in reversed(self._owned):
            entity.undeclare()
