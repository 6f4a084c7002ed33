"""Hanging-payload statics (thesis 3.1.2, (3.24)-(3.36)).

Orientation is (roll, pitch, yaw), Z-Y-X as the vehicles' (3.2). Moments are taken about the
payload's centre of mass.
"""

from ._pyquad import _payload as _native

tensions = _native.tensions
inverse_kinematics = _native.inverse_kinematics
attachment_points = _native.attachment_points
tether_force = _native.tether_force

__all__ = ["tensions", "inverse_kinematics", "attachment_points", "tether_force"]
