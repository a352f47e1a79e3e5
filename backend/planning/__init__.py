"""Motion planning: the rest-to-rest Cartesian quintic of the assistance (paper Sec. 4.3)."""

from .quintic import CartesianQuintic, PathSample, quintic_scaling

__all__ = ["CartesianQuintic", "PathSample", "quintic_scaling"]
