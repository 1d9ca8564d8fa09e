"""The Plant interface: the built-in plant behind it reproduces the compiled loop exactly."""

import numpy as np

from dtaas import Params, load_scenario, simulate
from dtaas.control.controller import Controller
from dtaas.interface import HydraulicPlant, run_with_plant


def test_python_loop_through_the_interface_equals_the_compiled_loop():
    p = Params()
    sc = load_scenario("step-disturbance", p)
    compiled = simulate(sc, "asmc", params=p)
    plant = HydraulicPlant(p, n_samples=len(compiled.t))
    loop = run_with_plant(plant, (Controller("asmc", params=p), Controller("asmc", params=p)),
                          sc, p.platform.spacing)
    assert np.array_equal(loop["u"], compiled.u)
    assert np.array_equal(loop["x_meas"], compiled.x_meas)
