"""The protocol package's exceptions: one base class, foreign errors wrapped once."""


class ProtocolError(Exception):
    """Base class of every error raised by `protocol`."""


class EncodeError(ProtocolError, ValueError):
    """A value cannot be put on the wire (unknown message or signal, or out of range)."""


class BusUnavailable(ProtocolError):
    """The CAN bus could not be opened; the message names the interface and channel."""


class ConfigError(ProtocolError, ValueError):
    """The rig configuration is missing, malformed or out of bounds."""
