"""The one error root of the services package."""


class ServiceError(Exception):
    """Base of every error a service or the launcher reports to the user (one line, no trace)."""


class ConfigError(ServiceError):
    """Invalid configuration, found at start-up; the message says what to change."""


class ParticipantLost(ServiceError):
    """A lockstep participant vanished (its liveliness token disappeared)."""


class WaitTimeout(ServiceError):
    """A wait for a message ran past its timeout."""


class Stopping(ServiceError):
    """SIGTERM/SIGINT asked the service to stop (a clean exit, not a failure)."""
