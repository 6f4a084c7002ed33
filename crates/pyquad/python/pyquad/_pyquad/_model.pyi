"""Quadcopter model (thesis 3.1.1): x (12) = [x, y, z, vx, vy, vz, roll, pitch, yaw, wx, wy, wz],
u (4) = [T, tau_roll, tau_pitch, tau_yaw], PWM in percent."""

from typing import Optional

import numpy as np
import numpy.typing as npt

from . import Params

__all__ = ["dynamics", "jacobians", "mixer", "thrust_torque", "hover_pwm"]

def dynamics(x: npt.ArrayLike, u: npt.ArrayLike, d: Optional[npt.ArrayLike] = None, params: Optional[Params] = None) -> npt.NDArray[np.float64]:
    """State derivative (3.11)-(3.22), d an external world-frame force [N]."""

def jacobians(x: npt.ArrayLike, u: npt.ArrayLike, params: Optional[Params] = None) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Analytic Jacobians (A (12, 12), B (12, 4))."""

def mixer(u_phys: npt.ArrayLike, params: Optional[Params] = None) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.bool_]]:
    """Mixer (3.10)/(3.57): (pwm (4,), clipped (4,))."""

def thrust_torque(pwm: npt.ArrayLike, params: Optional[Params] = None) -> npt.NDArray[np.float64]:
    """Thrust and torques (3.9) of a PWM (4,): [T, tau_roll, tau_pitch, tau_yaw]."""

def hover_pwm(params: Optional[Params] = None) -> float:
    """Hover PWM (3.59) [%]."""
