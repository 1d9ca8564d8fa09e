"""dtaas: simulation and control of a drilling-tool attitude adjustment system.

The public API: parameters, scenarios, the closed-loop simulator, metrics and controllers.
"""

from .control.gains import GainSet, load_gains
from .errors import InputError
from .params import Params, load_params
from .scenario import Scenario, builtin_names, load_scenario
from .simulate import Result, simulate

__all__ = ["GainSet", "InputError", "Params", "Result", "Scenario", "builtin_names",
           "load_gains", "load_params", "load_scenario", "simulate"]
__version__ = "0.1.0"
