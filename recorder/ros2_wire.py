"""rmw_zenoh's wire format (ROS 2 Jazzy and later, ``rmw_zenoh_cpp``), what the ROS 2 bridge
speaks so that ROS 2 nodes on the same Zenoh router see its topics (docs/design.md §6.1).

- data key expression ``<domain>/<topic>/<dds type>/<type hash>``: the topic's fully
  qualified name without its leading ``/`` (``0/hand/h0/joint_states/...``: its ``/`` stay
  chunk separators), the type DDS-mangled (``sensor_msgs::msg::dds_::JointState_``), the
  hash ``RIHS01_<sha256>``; so the last two chunks of a key are always type and hash
  (:func:`any_type_key`, :func:`key_type`);
- payload: the message in CDR with its 4-byte encapsulation header;
- attachment of every sample: int64 sequence number, int64 source timestamp (ns, wall
  clock), the 16-byte source GID as a sequence (length 16 as one byte, then the bytes), all
  little-endian (zenoh-ext's serializer, as rmw_zenoh writes it);
- liveliness tokens (``ros2 node list`` / ``topic list`` / ``topic info``):
  ``@ros2_lv/<domain>/<zid>/<nid>/<id>/<kind>/<enclave>/<ns>/<node>`` for the node (kind
  ``NN``, id = nid) and ``.../<topic>/<type>/<hash>/<qos>`` for a publisher (``MP``) or a
  subscription (``MS``); ``/`` inside a name as ``%``, an empty name as ``%``; QoS the
  default reliable / volatile / keep-last 10 as ``::,10:,:,:,,``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import struct

ADMIN_SPACE = "@ros2_lv"
NODE, PUBLISHER, SUBSCRIPTION = "NN", "MP", "MS"
#: rmw's default profile (reliable, volatile, keep last 10), every other field its default.
DEFAULT_QOS = "::,10:,:,:,,"
GID_SIZE = 16


def dds_type(typename: str) -> str:
    """``sensor_msgs/msg/JointState`` -> ``sensor_msgs::msg::dds_::JointState_``."""
    pkg, kind, name = typename.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def mangle(name: str) -> str:
    """A name as one key chunk: ``/`` as ``%``; empty as ``%``."""
    return name.replace("/", "%") or "%"


def ros_type(dds: str) -> str:
    """``sensor_msgs::msg::dds_::JointState_`` -> ``sensor_msgs/msg/JointState``; ValueError
    for a chunk that is not a DDS-mangled type name."""
    parts = dds.split("::")
    if len(parts) != 4 or parts[2] != "dds_" or not parts[3].endswith("_") or "" in parts:
        raise ValueError(f"{dds!r} is not a DDS type name (pkg::msg::dds_::Name_)")
    return f"{parts[0]}/{parts[1]}/{parts[3][:-1]}"


def topic_key(domain: int, topic: str, typename: str, type_hash: str) -> str:
    return f"{domain}/{topic.strip('/')}/{dds_type(typename)}/{type_hash}"


def any_type_key(domain: int, topic: str) -> str:
    """The key expression of every sample on ``topic``, whatever its type and hash."""
    return f"{domain}/{topic.strip('/')}/*/*"


def key_type(key: str) -> tuple[str, str]:
    """(ROS type name, type hash) a data key announces; ValueError for a type chunk that is
    not a DDS type name."""
    *_, dds, type_hash = key.split("/")
    return ros_type(dds), type_hash


def gid(zid: str, entity: int) -> bytes:
    """A stable 16-byte GID of one entity of a session."""
    return hashlib.sha256(f"{zid}/{entity}".encode()).digest()[:GID_SIZE]


def attachment(seq: int, t_ns: int, source_gid: bytes) -> bytes:
    return struct.pack("<qqB", seq, t_ns, len(source_gid)) + source_gid


def parse_attachment(data: bytes) -> tuple[int, int, bytes]:
    """(sequence number, timestamp ns, GID); ValueError for a malformed one."""
    if len(data) < 17:
        raise ValueError(f"attachment of {len(data)} bytes (at least 17)")
    seq, t_ns, n = struct.unpack_from("<qqB", data)
    if len(data) != 17 + n:
        raise ValueError(f"attachment of {len(data)} bytes, its GID says {17 + n}")
    return seq, t_ns, data[17:]


@dataclasses.dataclass(frozen=True)
class RosNode:
    """One ROS 2 node as rmw_zenoh announces it."""

    domain: int
    zid: str
    namespace: str
    name: str
    nid: int = 0
    enclave: str = ""

    def _base(self, entity: int, kind: str) -> str:
        return (
            f"{ADMIN_SPACE}/{self.domain}/{self.zid}/{self.nid}/{entity}/{kind}/"
            f"{mangle(self.enclave)}/{mangle(self.namespace)}/{mangle(self.name)}"
        )

    def token(self) -> str:
        return self._base(self.nid, NODE)

    def endpoint_token(
        self, entity: int, kind: str, topic: str, typename: str, type_hash: str
    ) -> str:
        return (
            f"{self._base(entity, kind)}/{mangle(topic)}/{dds_type(typename)}/{type_hash}/"
            f"{DEFAULT_QOS}"
        )
