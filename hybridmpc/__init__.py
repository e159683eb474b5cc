"""hybridmpc: hybrid model predictive control of piecewise-affine systems.

Flagship: backlash at the input of a stable linear plant (Seron, Yoo & Goodwin, IFAC 2005).
"""

from .errors import HybridMPCError, InfeasibleError, ModelError, SolverError
from .systems import Backlash, BacklashSystem, LinearPlant, LinearSystem, PWAMode, PWASystem
from .problem import HorizonProblem, Solution, STATUSES
from .methods import EXACT_METHODS, METHODS
from . import examples

__version__ = "0.1.0"

__all__ = [
    "HybridMPCError", "InfeasibleError", "ModelError", "SolverError",
    "Backlash", "BacklashSystem", "LinearPlant", "LinearSystem", "PWAMode", "PWASystem",
    "HorizonProblem", "Solution", "STATUSES", "METHODS", "EXACT_METHODS", "examples",
    "__version__",
]
