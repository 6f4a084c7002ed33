"""Scenarios of the simulator (``pyquad.sim`` wraps these)."""

from typing import Any, Optional, Sequence

__all__ = ["run", "scenarios"]

def run(
    scenario: str,
    overrides: Sequence[tuple[str, str]] = ...,
    profile: Optional[str] = None,
    log_path: Optional[str] = None,
    no_log: bool = False,
) -> dict[str, Any]:
    """Runs a scenario; arrays t (K,), x (V, K, 12), pwm, refs, disturbance, payload_* and
    tensions (or None), metrics (JSON text), log_path, scenario, description, faults (list of
    dicts: kind, vehicle, start, duration) and failsafe (list of dicts: t, vehicle, previous,
    mode, trigger, reaction, detail)."""

def scenarios() -> list[tuple[str, str, str]]:
    """The shipped scenarios as (name, description, path)."""
