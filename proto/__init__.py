"""The wire contract: key expressions (:mod:`qddhand.proto.keys`) and messages
(:mod:`qddhand.proto.messages`)."""

from qddhand.proto.errors import ProtoError

__all__ = ["ProtoError"]
