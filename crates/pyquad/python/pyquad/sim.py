"""Scenarios of the simulator, flown by the same autopilot as the ``flight`` binary.

    res = pyquad.sim.run("x_step", duration=4.0)             # top-level keys as keywords
    res = pyquad.sim.run("hover", overrides={"vehicles[0].initial_yaw": 0.5})
    res = pyquad.sim.run("x_step", plant__rate_hz=800)        # "__" stands for "." in keywords
    res.t, res.x, res.pwm, res.refs, res.metrics, res.log_path
    res.faults, res.failsafe    # a scenario's [[faults]] and the failsafe's reactions
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ._pyquad import _sim as _native

__all__ = ["SimResult", "run", "scenarios", "toml_value"]

#: Keywords that name nested scenario keys directly (thesis 4.1 sweeps).
ALIASES = {
    "strategy": "network.strategy",
    "delay_steps": "network.delay_steps",
    "jitter_steps": "network.jitter_steps",
    "loss_probability": "network.loss_probability",
    "prediction_index": "network.prediction_index",
    "ramp": "planner.ramp",
}


@dataclass
class SimResult:
    """A finished run. Arrays are indexed (vehicle, sample, ...); samples at the control rate."""

    scenario: str
    description: str
    t: np.ndarray  # (K,) s
    x: np.ndarray  # (V, K, 12) states
    pwm: np.ndarray  # (V, K, 4) applied PWM, %
    refs: np.ndarray  # (V, K, 4) target x, y, z, yaw
    disturbance: np.ndarray  # (V, K, 3) external force, N
    metrics: dict
    log_path: str | None
    #: With a ``[payload]``: (K, 6) x, y, z, roll, pitch, yaw of the payload, its reference, and
    #: the tether tensions (N, K) in N, tether × sample; None without a payload.
    payload_pose: np.ndarray | None = None
    payload_reference: np.ndarray | None = None
    tensions: np.ndarray | None = None
    #: The scenario's ``[[faults]]``: dicts with ``kind``, ``vehicle``, ``start``, ``duration``
    #: (s; infinite: to the end).
    faults: list[dict] = field(default_factory=list)
    #: The failsafe's transitions, in each vehicle's order: dicts with ``t``, ``vehicle``,
    #: ``previous``, ``mode``, ``trigger``, ``reaction``, ``detail``.
    failsafe: list[dict] = field(default_factory=list)


def toml_value(value: Any) -> str:
    """Formats a Python value as a TOML value (for scenario overrides)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float, np.integer, np.floating)):
        return repr(float(value)) if isinstance(value, (float, np.floating)) else str(int(value))
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, (list, tuple, np.ndarray)):
        return "[" + ", ".join(toml_value(v) for v in list(value)) + "]"
    raise ValueError(f"cannot use {value!r} as a scenario value")


def run(
    scenario: str,
    *,
    profile: str | None = None,
    log_path: str | None = None,
    no_log: bool = False,
    overrides: dict[str, Any] | None = None,
    **fields: Any,
) -> SimResult:
    """Runs ``scenario`` (a name in ``scenarios/`` or a path) and returns its result.

    Any scenario field can be overridden: as a keyword for top-level keys (``duration=3``),
    with ``__`` for nesting (``plant__rate_hz=800``), by dotted path in ``overrides``, and the
    network keys by name (``strategy="distributed", delay_steps=5``; see ``ALIASES``).
    ``metrics`` carries ``e_f``, ``toa``, ``toa_final`` and ``min_distance`` for multi-agent runs,
    and ``metrics["payload"]`` (position and orientation error, swing, slack events, tensions)
    with a payload, whose arrays are ``payload_pose``, ``payload_reference`` and ``tensions``.
    Bad fields raise ``ValueError`` naming them.
    """
    pairs = [(ALIASES.get(key, key.replace("__", ".")), toml_value(v)) for key, v in fields.items()]
    pairs += [(key, toml_value(v)) for key, v in (overrides or {}).items()]
    out = _native.run(scenario, pairs, profile, log_path, no_log)
    return SimResult(
        scenario=out["scenario"],
        description=out["description"],
        t=out["t"],
        x=out["x"],
        pwm=out["pwm"],
        refs=out["refs"],
        disturbance=out["disturbance"],
        metrics=json.loads(out["metrics"]),
        log_path=out["log_path"],
        payload_pose=out["payload_pose"],
        payload_reference=out["payload_reference"],
        tensions=out["tensions"],
        faults=out["faults"],
        failsafe=out["failsafe"],
    )


def scenarios() -> list[dict]:
    """The shipped scenarios: dicts with ``name``, ``description``, ``path``."""
    return [dict(name=n, description=d, path=p) for n, d, p in _native.scenarios()]
