"""hybridmpc: hybrid model predictive control of piecewise-affine systems.

Flagship: backlash at the input of a linear plant (Seron, Yoo & Goodwin, IFAC 2005).
The package is layered (``docs/architecture.md``): systems → problem → formulations → methods →
control → simulate → bench / reproduce / cli. Importing it loads no solver package (CVXPY,
SCIP, numba, HiGHS, Dask): each is imported when a method that needs it first runs.
"""

from .errors import HybridMPCError, InfeasibleError, ModelError, ModelWarning, SolverError
from .systems import Backlash, BacklashSystem, LinearPlant, LinearSystem, PWAMode, PWASystem
from .problem import HorizonProblem, Solution, STATUSES
from .methods import EXACT_METHODS, METHODS, REGISTRY, solve
from . import examples

from importlib.metadata import PackageNotFoundError as _PackageNotFoundError, version as _version

try:  # the one version is pyproject.toml's, read from the installed package's metadata
    __version__ = _version("hybridmpc")
except _PackageNotFoundError:  # pragma: no cover - a source tree on sys.path, not installed
    __version__ = "0+unknown"

__all__ = [
    "HybridMPCError", "InfeasibleError", "ModelError", "ModelWarning", "SolverError",
    "Backlash", "BacklashSystem", "LinearPlant", "LinearSystem", "PWAMode", "PWASystem",
    "HorizonProblem", "Solution", "STATUSES", "METHODS", "EXACT_METHODS", "REGISTRY", "solve", "examples",
    "__version__",
]
