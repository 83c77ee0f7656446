"""The one error root of the wire contract."""


class ProtoError(Exception):
    """A payload or key that does not satisfy the wire contract.

    The message names the message type and the offending field, so a rejection counted by a
    service can also be logged in one readable line.
    """
