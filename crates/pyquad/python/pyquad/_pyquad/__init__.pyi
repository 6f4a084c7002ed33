"""Type stubs of the native module ``pyquad._pyquad`` (pyo3), built from ``crates/pyquad/src``.

Array arguments accept anything ``numpy.asarray(..., float64)`` takes; shapes are checked and
non-finite values refused with ``ValueError`` naming the argument.
"""

from typing import Any, Optional, Union, final

import numpy as np
import numpy.typing as npt

from . import _log as _log
from . import _model as _model
from . import _payload as _payload
from . import _planner as _planner
from . import _sim as _sim

_ArrayLike = npt.ArrayLike
_FloatArray = npt.NDArray[np.float64]

__all__ = [
    "__version__",
    "Ekf",
    "Fmpc",
    "Madgwick",
    "Params",
    "PositionKf",
    "dare",
    "fix_noise_std",
    "identify_inertia",
    "multilaterate",
    "position_floor",
    "quat_to_euler",
    "_log",
    "_model",
    "_payload",
    "_planner",
    "_sim",
]

__version__: str

@final
class Params:
    """Physical parameters of a quadcopter (thesis 3.6), validated; fields read as attributes."""

    mass: float
    gravity: float
    lift_constant: float
    motor_constant: float
    drag_constant: float
    arm_length: float
    inertia_xx: float
    inertia_yy: float
    inertia_zz: float
    air_friction: float
    pwm_min: float
    pwm_max: float
    motor_time_constant: float
    def __new__(cls, **overrides: float) -> Params: ...
    @staticmethod
    def default() -> Params: ...
    @staticmethod
    def from_toml(text: str) -> Params: ...
    @staticmethod
    def from_files(*paths: str) -> Params: ...
    @staticmethod
    def field_names() -> list[str]: ...
    def replace(self, **overrides: float) -> Params: ...
    def to_dict(self) -> dict[str, float]: ...
    def to_toml(self) -> str: ...
    @property
    def hover_pwm(self) -> float:
        """PWM that holds the vehicle in hover (3.59) [%]."""
    def __eq__(self, other: object, /) -> bool: ...

def dare(a: _ArrayLike, b: _ArrayLike, q: _ArrayLike, r: _ArrayLike) -> _FloatArray:
    """Stabilising solution P (n, n) of the discrete algebraic Riccati equation (3.60)."""

@final
class Fmpc:
    """Fast MPC (Wang & Boyd, thesis 2.1.2) of x+ = A x + B u over horizon T."""

    def __new__(
        cls,
        a: _ArrayLike,
        b: _ArrayLike,
        q: _ArrayLike,
        r: _ArrayLike,
        qf: _ArrayLike,
        t: int,
        kappa: float,
        kmax: int,
        u_min: _ArrayLike,
        u_max: _ArrayLike,
        x_min: Optional[_ArrayLike] = None,
        x_max: Optional[_ArrayLike] = None,
        embedding: Optional[_ArrayLike] = None,
    ) -> Fmpc:
        """`embedding` E (n, k): solve on y where the dynamics keep x = E y + e (exact)."""
    def solve(
        self,
        x0: _ArrayLike,
        x_ref: Optional[_ArrayLike] = None,
        u_ref: Optional[_ArrayLike] = None,
        u_min: Optional[_ArrayLike] = None,
        u_max: Optional[_ArrayLike] = None,
    ) -> dict[str, Any]:
        """dict(u0 (m,), x (T, n), u (T, m), iterations, residual, status)."""
    def reset(self) -> None: ...
    @property
    def dims(self) -> tuple[int, int, int]:
        """(n, m, T)."""

@final
class Madgwick:
    """Madgwick IMU filter (3.76)-(3.80); quaternions (w, x, y, z), body to world."""

    def __new__(cls, beta: float = 0.05, dt: float = 0.01, q0: Optional[_ArrayLike] = None) -> Madgwick: ...
    def update(self, gyr: _ArrayLike, acc: _ArrayLike) -> _FloatArray: ...
    def run(self, gyr: _ArrayLike, acc: _ArrayLike) -> _FloatArray:
        """(N, 4) quaternions after each of N samples."""
    @property
    def q(self) -> _FloatArray: ...

@final
class PositionKf:
    """Linear KF on 3-D position fixes (4.2.1), constant velocity ("cv") or acceleration ("ca")."""

    def __new__(
        cls,
        model: str = "ca",
        dt: float = 0.1,
        q: float = 0.05,
        r: Union[float, _ArrayLike, None] = None,
        p0: Optional[_ArrayLike] = None,
    ) -> PositionKf: ...
    def step(self, z: Optional[_ArrayLike] = None) -> _FloatArray:
        """State after one step; None predicts only (2.10). Without p0 the first fix starts the
        filter, and None before it raises ValueError."""
    @property
    def rejected(self) -> int:
        """Fixes rejected by the chi-squared gate."""

@final
class Ekf:
    """The thesis' EKF (3.69)-(3.71) with disturbance states, or its decoupled form (3.72)-(3.75)."""

    def __new__(
        cls, decoupled: bool = False, params: Optional[Params] = None, x0: Optional[_ArrayLike] = None, dt: float = 0.01
    ) -> Ekf: ...
    def step(
        self,
        u: _ArrayLike,
        position: Optional[_ArrayLike] = None,
        attitude: Optional[_ArrayLike] = None,
        rates: Optional[_ArrayLike] = None,
    ) -> dict[str, _FloatArray]:
        """dict(state (12,), disturbance (3,) m/s^2, disturbance_force (3,) N)."""

def quat_to_euler(q: _ArrayLike) -> tuple[float, float, float]:
    """Z-Y-X Euler angles (roll, pitch, yaw) of a quaternion (w, x, y, z), (3.81)."""

def multilaterate(anchors: _ArrayLike, ranges: _ArrayLike, weights: Optional[_ArrayLike] = None) -> _FloatArray:
    """(s, 3) positions: both roots for 3 anchors, the weighted least-squares point for 4 or more."""

def identify_inertia(omega: _ArrayLike, tau: _ArrayLike, dt: float) -> float:
    """Moment of inertia of one axis by least squares (3.85)-(3.90)."""

def position_floor(
    accel_noise_std: float,
    gyro_noise_std: float,
    fix_noise_std: float,
    fix_rate_hz: float,
    imu_rate_hz: float = 100.0,
    gravity: float = 9.81,
) -> dict[str, float]:
    """The optimal filter's steady-state position error of one axis [m]: dict(sigma,
    sigma_after_fix, sigma_before_fix). Noise is per IMU sample; gyro_noise_std=0 for z."""

def fix_noise_std(anchors: _ArrayLike, position: _ArrayLike, range_noise_std: float) -> _FloatArray:
    """(3,) standard deviation per axis of a least-squares fix from ranges at `position` [m]."""
