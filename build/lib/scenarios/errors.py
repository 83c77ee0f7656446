"""The one error root of the scenarios package."""


class ScenarioError(Exception):
    """A scenario that cannot be loaded or is invalid; the message names the dotted key."""
