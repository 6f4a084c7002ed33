"""pyquad: the flight stack's models and algorithms from Python.

The same Rust code that flies the vehicles runs here, through pyo3. Arrays are numpy float64;
bad shapes or non-finite values raise ``ValueError`` naming the argument.

Submodules:
    model    -- 12-state dynamics, Jacobians, mixer (thesis 3.1.1)
    payload  -- hanging-payload statics: tensions, inverse kinematics (thesis 3.1.2)
    planner  -- formation, collision avoidance, reference ramp (thesis 3.3)
    sim      -- scenarios flown by the flight software, with metrics and MCAP logs (thesis 4.1)
    log      -- flight logs (MCAP, also ones cut short by a crash) read as numpy arrays
    plots    -- matplotlib figures of a log, a SIL flight or a scenario result (needs matplotlib:
                ``pip install pyquad[plots]``, imported when a figure is drawn)
    report   -- ``python -m pyquad.report <log or results dir>``: every figure as PNG, with an index
    ground   -- a ground station for the vehicles' MAVLink 2 ground link (needs pymavlink:
                ``pip install pyquad[ground]``; imported on first use, ``from pyquad import ground``)
Top level:
    Params   -- vehicle parameters
    dare     -- discrete algebraic Riccati equation (3.60)
    Fmpc     -- the fast MPC solver (thesis 2.1.2), sizes chosen at run time
    Madgwick, quat_to_euler, PositionKf, Ekf, multilaterate, identify_inertia -- estimation (3.4-3.6)
    position_floor, fix_noise_std -- the position error no estimator can beat with given sensors
"""

import sys as _sys
from typing import TYPE_CHECKING as _TYPE_CHECKING

from ._pyquad import (
    Ekf,
    Fmpc,
    Madgwick,
    Params,
    PositionKf,
    __version__,
    dare,
    fix_noise_std,
    identify_inertia,
    multilaterate,
    position_floor,
    quat_to_euler,
)
from . import _pyquad

# The native submodules as importable modules (`import pyquad._pyquad._log`), as the type
# stubs in _pyquad/ describe them.
for _name in ("_log", "_model", "_payload", "_planner", "_sim"):
    _sys.modules.setdefault(f"{__name__}._pyquad.{_name}", getattr(_pyquad, _name))
del _name

from . import log, model, payload, planner, plots, sim  # noqa: E402

if _TYPE_CHECKING:  # imported on first use at run time (__getattr__ below)
    from . import ground, report


def __getattr__(name: str) -> object:
    # `ground` needs pymavlink, an optional dependency, and `report` is a command: imported on
    # first use only.
    if name in ("ground", "report"):
        import importlib

        return importlib.import_module(f".{name}", __name__)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "Ekf",
    "Fmpc",
    "Madgwick",
    "Params",
    "PositionKf",
    "dare",
    "fix_noise_std",
    "ground",
    "identify_inertia",
    "log",
    "model",
    "multilaterate",
    "payload",
    "planner",
    "plots",
    "position_floor",
    "quat_to_euler",
    "report",
    "sim",
    "__version__",
]
