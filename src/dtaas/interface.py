"""The small interface where controllers and a plant meet, sample by sample.

Any plant (the built-in model, an FMU exported from Amesim or Simulink, the rig's I/O) that
implements :class:`Plant` can be driven by :func:`run_with_plant` and the Python
:class:`~dtaas.control.controller.Controller`. The built-in :class:`HydraulicPlant`, given
the run's length in samples (``n_samples``, for its pre-drawn sensor noise; without it the
sensors are noise-free), gives bit for bit the same run as the compiled loop of
:mod:`dtaas.simulate`.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from .control.controller import Controller, Measurement, Reference
from .errors import SimulationError
from .params import Params
from .plant.equilibrium import equilibrium_state
from .plant.layout import N_STATE, pack
from .plant.integrate import (INTEGRATORS, N_STATS, N_WORK, absolute_tolerances, advance,
                              failure_message)
from .plant.sensors import draw_noise, measure_cylinders, pack_sensors
from .scenario import Scenario


class Plant(Protocol):
    """A two-cylinder plant sampled at ``sample_time`` [s]."""
    sample_time: float

    def reset(self, x_front: float, x_rear: float) -> None:
        """Start at rest at the given rod positions [m]."""

    def measure(self, disturbance: np.ndarray) -> tuple[Measurement, Measurement]:
        """Sensor readings of the front and rear cylinders now; ``disturbance`` (2, N_DIST)
        carries the scenario's injected sensor faults (zeros for a real rig)."""

    def hold(self, commands: tuple[float, float], disturbance: np.ndarray) -> None:
        """Apply valve commands [V] for one sample period; ``disturbance`` is (2, N_DIST)."""


class HydraulicPlant:
    """The built-in truth model behind the :class:`Plant` interface."""

    def __init__(self, params: Params | None = None, seed: int | None = None,
                 n_samples: int = 0) -> None:
        self.params = params or Params()
        self.sample_time = self.params.simulation.sample_time
        self._k, self._sn = pack(self.params), pack_sensors(self.params)
        seed = self.params.simulation.seed if seed is None else seed
        self._noise_x, self._noise_p = draw_noise(self.params, n_samples, seed)
        self._work = np.empty((N_WORK, N_STATE))
        self._atol = absolute_tolerances()
        self._step = np.array([self.sample_time])
        self.integration = np.zeros(N_STATS, dtype=np.int64)   # evaluations, accepted, rejected
        self._meas = np.zeros((2, 3))
        self.state = np.zeros(N_STATE)
        self._k_sample = 0

    def reset(self, x_front: float, x_rear: float) -> None:
        self.state = equilibrium_state(self.params, x_front, x_rear)
        self._k_sample = 0
        self._step[0] = self.sample_time

    def measure(self, disturbance: np.ndarray) -> tuple[Measurement, Measurement]:
        k = self._k_sample
        noise_x = self._noise_x[k] if k < len(self._noise_x) else np.zeros(2)
        noise_p = self._noise_p[k] if k < len(self._noise_p) else np.zeros((2, 2))
        measure_cylinders(self.state, noise_x, noise_p, disturbance, self._sn, self._meas)
        return (Measurement(*self._meas[0]), Measurement(*self._meas[1]))

    def hold(self, commands: tuple[float, float], disturbance: np.ndarray) -> None:
        sim = self.params.simulation
        if not advance(INTEGRATORS[sim.integrator], self.state,
                       np.asarray(commands, dtype=np.float64), disturbance, self._k,
                       self.sample_time, sim.substeps, sim.rtol, self._atol, self._step,
                       self._work, self.integration, False):
            raise SimulationError(failure_message(f"sample {self._k_sample}", sim.integrator))
        self._k_sample += 1


def run_with_plant(plant: Plant, controllers: tuple[Controller, Controller],
                   scenario: Scenario, spacing: float, delay: bool = True) -> dict:
    """Drive ``plant`` through ``scenario`` sample by sample; returns arrays t, x_meas, u."""
    t, x_ref, v_ref = scenario.sampled_references(plant.sample_time, spacing)
    dist = scenario.disturbance_samples(t)
    plant.reset(x_ref[0, 0], x_ref[0, 1])
    for c in controllers:
        c.reset()
    held = np.zeros(2)
    x_meas = np.empty((len(t), 2))
    u = np.empty((len(t), 2))
    for k in range(len(t)):
        meas = plant.measure(dist[k])
        new = np.array([c.update(m, Reference(x_ref[k, i], v_ref[k, i]))
                        for i, (c, m) in enumerate(zip(controllers, meas))])
        if not delay:
            held = new
        x_meas[k] = [m.position for m in meas]
        u[k] = held
        plant.hold((held[0], held[1]), dist[k])
        if delay:
            held = new
    return {"t": t, "x_meas": x_meas, "u": u}
