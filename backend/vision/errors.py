"""The vision package's exceptions."""


class DegenerateTaps(ValueError):
    """The taps do not define a pose; the message names the problem and what is allowed."""
