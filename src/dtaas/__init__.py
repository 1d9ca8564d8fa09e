"""dtaas: simulation and control of a drilling-tool attitude adjustment system.

The public API: parameters, scenarios, the closed-loop simulator, metrics and controllers.
"""

from ._numba_cache import configure as _configure_numba_cache

_configure_numba_cache()   # before any kernel is decorated

from .control.gains import GainSet, load_gains  # noqa: E402
from .errors import InputError  # noqa: E402
from .params import Params, load_params  # noqa: E402
from .scenario import Scenario, builtin_names, load_scenario  # noqa: E402
from .simulate import Result, simulate  # noqa: E402

__all__ = ["GainSet", "InputError", "Params", "Result", "Scenario", "builtin_names",
           "load_gains", "load_params", "load_scenario", "simulate"]
__version__ = "0.1.0"
