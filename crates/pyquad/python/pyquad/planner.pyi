"""Path planning (thesis 3.3): formation references for N agents, collision avoidance, ramp."""

from typing import Any

import numpy.typing as npt

from ._pyquad._planner import Avoidance as Avoidance
from ._pyquad._planner import formation_reference as formation_reference
from ._pyquad._planner import ramp as ramp

__all__ = ["formation_reference", "avoidance_reference", "Avoidance", "ramp"]

def avoidance_reference(
    position: npt.ArrayLike,
    velocity: npt.ArrayLike,
    target: npt.ArrayLike,
    obstacles: npt.ArrayLike,
    **kwargs: Any,
) -> dict[str, Any]:
    """One-shot avoidance reference (no latched priority between calls): ``Avoidance(r_obs,
    r_obs_lim, step, speed_tolerance)`` from ``kwargs``, the rest to ``Avoidance.reference``."""
