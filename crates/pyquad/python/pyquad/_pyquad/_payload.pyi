"""Hanging-payload statics (thesis 3.1.2, (3.24)-(3.36)); 3 to 6 agents."""

from typing import Any, Optional, Union

import numpy as np
import numpy.typing as npt

__all__ = ["tensions", "inverse_kinematics", "attachment_points", "tether_force"]

def tensions(
    attach_points: npt.ArrayLike,
    agents: npt.ArrayLike,
    payload_mass: float,
    com: Optional[npt.ArrayLike] = None,
    gravity: float = 9.81,
    tolerance: float = 1e-2,
) -> npt.NDArray[np.float64]:
    """Tether tensions (N,) >= 0 that hold the payload (3.27)."""

def inverse_kinematics(
    attachments: npt.ArrayLike,
    payload_mass: float,
    position: Optional[npt.ArrayLike] = None,
    orientation: Optional[npt.ArrayLike] = None,
    tether_lengths: Union[float, npt.ArrayLike, None] = None,
    altitude: Optional[float] = None,
    tension_spread_max: Optional[float] = None,
    tension_max: Optional[float] = None,
    altitude_spread_max: Optional[float] = None,
    gravity: float = 9.81,
) -> dict[str, Any]:
    """dict(agents (N, 3), tensions (N,), residual, attachment_points (N, 3)), (3.27)-(3.35)."""

def attachment_points(attachments: npt.ArrayLike, position: Optional[npt.ArrayLike] = None, orientation: Optional[npt.ArrayLike] = None) -> npt.NDArray[np.float64]:
    """World attachment points (N, 3), (3.24)."""

def tether_force(agent: npt.ArrayLike, attachment: npt.ArrayLike, tension: float) -> npt.NDArray[np.float64]:
    """Force (3,) of a tether on its agent (3.36)."""
