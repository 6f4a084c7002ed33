"""Path planning (thesis 3.3): formation references, collision avoidance, reference ramp."""

from typing import Any, Optional, Sequence, Union, final

import numpy as np
import numpy.typing as npt

__all__ = ["formation_reference", "ramp", "Avoidance"]

def formation_reference(i: int, positions: npt.ArrayLike, distances: Union[float, npt.ArrayLike]) -> dict[str, Any]:
    """Formation reference of agent i (3.61)-(3.62): dict(point (2,), reason, fallback_pairs, residual)."""

def ramp(estimate: npt.ArrayLike, target: npt.ArrayLike, alpha: float = ...) -> npt.NDArray[np.float64]:
    """Reference ramp (3.68) in 2 or 3 dimensions; alpha defaults to 0.2 m."""

@final
class Avoidance:
    """Obstacle and inter-vehicle collision avoidance of one agent (3.65)-(3.67)."""

    def __new__(cls, r_obs: float = 0.5, r_obs_lim: float = 0.8, step: float = 0.2, speed_tolerance: float = 0.1) -> Avoidance: ...
    def reference(
        self,
        position: npt.ArrayLike,
        velocity: npt.ArrayLike,
        target: npt.ArrayLike,
        obstacles: npt.ArrayLike,
        velocities: Optional[npt.ArrayLike] = None,
        ids: Optional[Sequence[int]] = None,
        agents: Optional[Sequence[bool]] = None,
        agent_id: int = 0,
    ) -> dict[str, Any]:
        """dict(point (2,), mode, reason, obstacle)."""
