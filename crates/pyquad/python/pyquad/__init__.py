"""pyquad: the flight stack's models and algorithms from Python.

The same Rust code that flies the vehicles runs here, through pyo3. Arrays are numpy float64;
bad shapes or non-finite values raise ``ValueError`` naming the argument.

Submodules:
    model    -- 12-state dynamics, Jacobians, mixer (thesis 3.1.1)
    payload  -- hanging-payload statics: tensions, inverse kinematics (thesis 3.1.2)
    planner  -- formation, collision avoidance, reference ramp (thesis 3.3)
    sim      -- scenarios flown by the flight software, with metrics and MCAP logs (thesis 4.1)
    ground   -- a ground station for the vehicles' MAVLink 2 ground link (needs pymavlink:
                ``pip install pyquad[ground]``; imported on first use, ``from pyquad import ground``)
Top level:
    Params   -- vehicle parameters
    dare     -- discrete algebraic Riccati equation (3.60)
    Fmpc     -- the fast MPC solver (thesis 2.1.2), sizes chosen at run time
    Madgwick, quat_to_euler, PositionKf, Ekf, multilaterate, identify_inertia -- estimation (3.4-3.6)
"""

from ._pyquad import (
    Ekf,
    Fmpc,
    Madgwick,
    Params,
    PositionKf,
    __version__,
    dare,
    identify_inertia,
    multilaterate,
    quat_to_euler,
)
from . import model, payload, planner, sim


def __getattr__(name: str):
    # `ground` needs pymavlink, an optional dependency: imported on first use only.
    if name == "ground":
        import importlib

        return importlib.import_module(".ground", __name__)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "Ekf",
    "Fmpc",
    "Madgwick",
    "Params",
    "PositionKf",
    "dare",
    "ground",
    "identify_inertia",
    "model",
    "multilaterate",
    "payload",
    "planner",
    "quat_to_euler",
    "sim",
    "__version__",
]
