"""The one exception hierarchy of hand_model."""


class HandModelError(Exception):
    """Root of every error raised by hand_model."""


class UnreachableError(HandModelError):
    """A fingertip target lies outside the finger's reachable annulus."""


class ParamError(HandModelError):
    """An invalid, unknown or wrongly typed parameter; the message names the field."""
