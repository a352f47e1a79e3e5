"""The backend's exceptions: domain errors the API maps to status codes in one place."""


class BackendError(Exception):
    """Base class of every error the backend reports to a caller."""


class WrongMode(BackendError):
    """The command is not allowed in the current mode or activity (HTTP 409)."""


class NotReady(BackendError):
    """The arm cannot take the command now: faulted, not enabled, no feedback (HTTP 409)."""


class StaleView(NotReady):
    """Taps on a view whose camera is not live: its picture may no longer show where the
    object is (HTTP 409, kind ``stale_view``)."""


class NotFound(BackendError):
    """The thing asked for does not exist (yet): no target, say (HTTP 404)."""


class Unreachable(BackendError):
    """A goal or path the arm cannot follow (HTTP 422)."""


class PathCollision(Unreachable):
    """A planned path that would come too close to the site or to the arm itself
    (HTTP 422, kind ``collision``): the two solids, the clearance and where on the path."""

    def __init__(self, message: str, collision: dict, plan: object = None) -> None:
        super().__init__(message)
        self.collision = collision
        """``bodies``, ``clearance_mm``, ``at_s``, ``fraction`` of the path (0 .. 1), and
        ``stretch_s``: the span of the path's time around it that is too close."""
        self.plan = plan
        """The refused `Plan` (not sent anywhere: the station draws its path)."""


class BusFault(BackendError):
    """The CAN link to the controller is down or stale (HTTP 503)."""


class NotInControl(BackendError):
    """A motion command from a client that does not hold the control lock (HTTP 409)."""


class Unauthorized(BackendError):
    """No token, or one the backend does not know (HTTP 401)."""


class Forbidden(BackendError):
    """A valid token whose role may not do this (HTTP 403)."""


class AuditUnavailable(BackendError):
    """A command was carried out but its audit record is not on disk (HTTP 503)."""


class StalePlan(BackendError):
    """Go confirmed a plan that is no longer the pending one (HTTP 409)."""
