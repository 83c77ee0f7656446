"""The one error root of the recorder package."""


class RecordingError(Exception):
    """A recording that cannot be written, read or salvaged; the message says why and what to do."""
