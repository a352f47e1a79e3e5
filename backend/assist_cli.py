"""`uw3hil assist`: the assistance chain once, from a file of six taps."""

from .cli import add_assist_arguments as add_arguments
from .cli import run_assist as run

__all__ = ["add_arguments", "run"]
