"""pyquad: the flight stack's models and algorithms from Python.

The same Rust code that flies the vehicles runs here, through pyo3. Arrays are numpy float64;
bad shapes or non-finite values raise ``ValueError`` naming the argument.

Submodules:
    model    -- 12-state dynamics, Jacobians, mixer (thesis 3.1.1)
    payload  -- hanging-payload statics: tensions, inverse kinematics (thesis 3.1.2)
"""

from ._pyquad import Params, __version__
from . import model, payload

__all__ = ["Params", "model", "payload", "__version__"]
