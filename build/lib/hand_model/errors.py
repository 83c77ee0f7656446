"""The one exception hierarchy of hand_model."""


class HandModelError(Exception):
    """Root of every error raised by hand_model."""


class UnreachableError(HandModelError):
    """A fingertip target lies outside the finger's reachable annulus."""


class TableError(HandModelError, ValueError):
    """An invalid value in a table of parameters; the message starts with its dotted path."""


class ParamError(TableError):
    """An invalid, unknown or wrongly typed hand parameter; the message names the field."""
