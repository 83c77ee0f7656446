"""The wire contract: key expressions (:mod:`proto.keys`) and messages (:mod:`proto.messages`)."""

from proto.errors import ProtoError

__all__ = ["ProtoError"]
