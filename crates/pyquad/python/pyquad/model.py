"""Quadcopter model (thesis 3.1.1): dynamics (3.11)-(3.22), Jacobians, mixer (3.9)/(3.10).

State x = [x, y, z, vx, vy, vz, roll, pitch, yaw, wx, wy, wz]; input u = [T, tau_roll,
tau_pitch, tau_yaw]; PWM in percent. ``params`` defaults to ``Params.default()``.
"""

from ._pyquad import _model as _native

dynamics = _native.dynamics
jacobians = _native.jacobians
mixer = _native.mixer
thrust_torque = _native.thrust_torque
hover_pwm = _native.hover_pwm

__all__ = ["dynamics", "jacobians", "mixer", "thrust_torque", "hover_pwm"]
