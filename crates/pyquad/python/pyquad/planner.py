"""Path planning (thesis 3.3): formation references for N agents, collision avoidance, ramp.

    pyquad.planner.formation_reference(0, positions, 1.0)   # regular polygon of side 1 m
    av = pyquad.planner.Avoidance(r_obs=0.5); av.reference(p, v, target, obstacles)
    pyquad.planner.ramp(estimate, target, alpha=0.2)
"""

from ._pyquad import _planner as _native

formation_reference = _native.formation_reference
ramp = _native.ramp
Avoidance = _native.Avoidance


def avoidance_reference(position, velocity, target, obstacles, **kwargs):
    """One-shot avoidance reference (no latched priority between calls); see ``Avoidance``."""
    params = {k: kwargs.pop(k) for k in ("r_obs", "r_obs_lim", "step", "speed_tolerance") if k in kwargs}
    return Avoidance(**params).reference(position, velocity, target, obstacles, **kwargs)


__all__ = ["formation_reference", "avoidance_reference", "Avoidance", "ramp"]
