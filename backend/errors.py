"""The backend's exceptions: domain errors the API maps to status codes in one place."""


class BackendError(Exception):
    """Base class of every error the backend reports to a caller."""


class WrongMode(BackendError):
    """The command is not allowed in the current mode or activity (HTTP 409)."""


class NotReady(BackendError):
    """The arm cannot take the command now: faulted, not enabled, no feedback (HTTP 409)."""


class Unreachable(BackendError):
    """A goal or path the arm cannot follow (HTTP 422)."""


class BusFault(BackendError):
    """The CAN link to the controller is down or stale (HTTP 503)."""
