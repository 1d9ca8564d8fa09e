"""The small interface where controllers and a plant meet, sample by sample.

Any plant (the built-in model, an FMU exported from Amesim or Simulink, the rig's I/O) that
implements :class:`Plant` can be driven by :func:`run_with_plant` and the Python
:class:`~dtaas.control.controller.Controller` (or a joint policy's
:class:`~dtaas.control.policy.JointController`); :func:`simulate_with_plant` makes that run a
:class:`~dtaas.simulate.Result` like :func:`~dtaas.simulate.simulate`'s. The built-in
:class:`HydraulicPlant`, given the run's length in samples (``n_samples``, for its pre-drawn
sensor noise; without it the sensors are noise-free), gives bit for bit the same run as the
compiled loop of :mod:`dtaas.simulate`.
"""

from __future__ import annotations

import dataclasses
from typing import Protocol

import numpy as np

from .control.controller import Controller, Measurement, Reference
from .control.gains import GainSet, load_gains
from .control.plugins import resolve
from .control.policy import JointController
from .errors import InputError, SimulationError
from .params import Params
from .plant.equilibrium import equilibrium_state
from .plant.layout import N_CYL_STATE, N_STATE, P1, P2, V, X, XV, pack
from .plant.integrate import (INTEGRATORS, N_STATS, N_WORK, absolute_tolerances, advance,
                              failure_message)
from .plant.sensors import draw_noise, measure_cylinders, pack_sensors
from .scenario import Scenario
from .simulate import Result

# what a plant's optional signals() gives per cylinder: position [m], velocity [m/s], cap and
# rod pressure [Pa], spool [-] (its states X, V, P1, P2, XV)
SIGNALS = ("position", "velocity", "pressure_cap", "pressure_rod", "spool")
_SIGNAL_STATES = [X, V, P1, P2, XV]


class Plant(Protocol):
    """A two-cylinder plant sampled at ``sample_time`` [s].

    A plant may also have ``signals()``: its own (true) :data:`SIGNALS` now, (2, 5), NaN
    where it does not know one, and ``seed``: the seed its sensor noise was drawn with; both
    are recorded by :func:`simulate_with_plant`.
    """
    sample_time: float

    def reset(self, x_front: float, x_rear: float) -> None:
        """Start at rest at the given rod positions [m]."""

    def measure(self, disturbance: np.ndarray) -> tuple[Measurement, Measurement]:
        """Sensor readings of the front and rear cylinders now; ``disturbance`` (2, N_DIST)
        carries the scenario's injected sensor faults (zeros for a real rig)."""

    def hold(self, commands: tuple[float, float], disturbance: np.ndarray) -> None:
        """Apply valve commands [V] for one sample period; ``disturbance`` is (2, N_DIST)."""


def state_signals(state: np.ndarray) -> np.ndarray:
    """The :data:`SIGNALS` (2, 5) of a plant state vector (``dtaas.plant.layout``)."""
    return state.reshape(2, N_CYL_STATE)[:, _SIGNAL_STATES]


class SensorModel:
    """The built-in sensors (``params.sensors``: noise drawn once per run of ``n_samples``,
    quantisation, range) with the scenario's injected sensor faults, on a plant's state
    vector; ``seed`` None: ``params.simulation.seed``."""

    def __init__(self, params: Params, seed: int | None, n_samples: int) -> None:
        self.seed = params.simulation.seed if seed is None else seed
        self._sn = pack_sensors(params)
        self._noise_x, self._noise_p = draw_noise(params, n_samples, self.seed)
        self._meas = np.zeros((2, 3))

    def reset(self) -> None:
        """Forget the last reading (what a stuck sensor repeats), as at a run's start."""
        self._meas[:] = 0.0

    def read(self, k: int, state: np.ndarray,
             disturbance: np.ndarray) -> tuple[Measurement, Measurement]:
        """The readings of sample ``k`` of the plant in ``state`` (N_STATE,)."""
        noise_x = self._noise_x[k] if k < len(self._noise_x) else np.zeros(2)
        noise_p = self._noise_p[k] if k < len(self._noise_p) else np.zeros((2, 2))
        measure_cylinders(state, noise_x, noise_p, disturbance, self._sn, self._meas)
        return (Measurement(*self._meas[0]), Measurement(*self._meas[1]))


class HydraulicPlant:
    """The built-in truth model behind the :class:`Plant` interface."""

    def __init__(self, params: Params | None = None, seed: int | None = None,
                 n_samples: int = 0) -> None:
        self.params = params or Params()
        self.sample_time = self.params.simulation.sample_time
        self._k = pack(self.params)
        self.sensors = SensorModel(self.params, seed, n_samples)
        self.seed = self.sensors.seed
        self._work = np.empty((N_WORK, N_STATE))
        self._atol = absolute_tolerances()
        self._step = np.array([self.sample_time])
        self.integration = np.zeros(N_STATS, dtype=np.int64)   # evaluations, accepted, rejected
        self.state = np.zeros(N_STATE)
        self._k_sample = 0

    def reset(self, x_front: float, x_rear: float) -> None:
        self.state = equilibrium_state(self.params, x_front, x_rear)
        self.sensors.reset()
        self._k_sample = 0
        self._step[0] = self.sample_time

    def measure(self, disturbance: np.ndarray) -> tuple[Measurement, Measurement]:
        return self.sensors.read(self._k_sample, self.state, disturbance)

    def signals(self) -> np.ndarray:
        return state_signals(self.state)

    def hold(self, commands: tuple[float, float], disturbance: np.ndarray) -> None:
        sim = self.params.simulation
        if not advance(INTEGRATORS[sim.integrator], self.state,
                       np.asarray(commands, dtype=np.float64), disturbance, self._k,
                       self.sample_time, sim.substeps, sim.rtol, self._atol, self._step,
                       self._work, self.integration, False):
            raise SimulationError(failure_message(f"sample {self._k_sample}", sim.integrator))
        self._k_sample += 1


def run_with_plant(plant: Plant, controllers: tuple[Controller, Controller] | JointController,
                   scenario: Scenario, spacing: float, delay: bool = True) -> dict:
    """Drive ``plant`` through ``scenario`` sample by sample, under a controller per
    cylinder or one joint controller (``joint`` true: ``update(measurements, references)``
    of both cylinders -> both commands [V]); returns arrays (N, 2, ...):
    ``t``, the scenario's ``x_ref``, ``v_ref`` and ``dist``, ``meas`` (measured position [m],
    cap and rod pressure [Pa]), ``x_meas`` (its positions), ``signals`` (the plant's own
    :data:`SIGNALS` at ``t_k``; NaN where it has no ``signals()`` or does not know one) and
    ``u`` (the command held over ``[t_k, t_k+1)``)."""
    t, x_ref, v_ref = scenario.sampled_references(plant.sample_time, spacing)
    dist = scenario.disturbance_samples(t)
    own = getattr(plant, "signals", None)
    joint = getattr(controllers, "joint", False)
    plant.reset(x_ref[0, 0], x_ref[0, 1])
    for c in ((controllers,) if joint else controllers):
        c.reset()
    held = np.zeros(2)
    meas_all = np.empty((len(t), 2, 3))
    signals = np.full((len(t), 2, len(SIGNALS)), np.nan)
    u = np.empty((len(t), 2))
    for k in range(len(t)):
        meas = plant.measure(dist[k])
        if own is not None:
            signals[k] = own()
        refs = [Reference(x_ref[k, i], v_ref[k, i]) for i in range(2)]
        new = (np.array(controllers.update(meas, refs)) if joint else
               np.array([c.update(m, r) for c, m, r in zip(controllers, meas, refs)]))
        if not delay:
            held = new
        meas_all[k] = [(m.position, m.pressure_cap, m.pressure_rod) for m in meas]
        u[k] = held
        plant.hold((held[0], held[1]), dist[k])
        if delay:
            held = new
    return {"t": t, "x_ref": x_ref, "v_ref": v_ref, "dist": dist, "meas": meas_all,
            "x_meas": meas_all[:, :, 0], "signals": signals, "u": u}


class _Recorded:
    """A :class:`Controller` (or a joint policy's :class:`JointController`) that records its
    diagnostics (surface, disturbance estimate, nodes, fault code) after every update: a row
    per cylinder it commands."""

    def __init__(self, controller: Controller | JointController) -> None:
        self.controller = controller
        self.joint = getattr(controller, "joint", False)
        self.rows: list[tuple[tuple[float, float, int, int], ...]] = []

    def reset(self) -> None:
        self.controller.reset()
        self.rows.clear()

    def update(self, *sample):
        u = self.controller.update(*sample)
        diagnostics = self.controller.diagnostics
        self.rows.append(tuple((d.surface, d.disturbance_estimate, d.nodes, d.fault_code)
                               for d in (diagnostics if self.joint else (diagnostics,))))
        return u


def simulate_with_plant(plant: Plant, scenario: Scenario, controller: str = "asmc", *,
                        params: Params, gains: GainSet | str = "paper",
                        design_params: Params | None = None) -> Result:
    """Run one controller on both cylinders of ``plant`` through ``scenario``: the
    :func:`~dtaas.simulate.simulate` of another plant (``params``: the run's sample time,
    computation delay and platform spacing; ``design_params``: what the controllers believe,
    default ``params``).

    The Result's true signals are the plant's ``signals()`` where it gives them; where it
    does not, ``x``, ``p1``, ``p2`` hold the measured ones (so the metrics are on the
    measured position) and ``v``, ``spool`` NaN. ``seed`` is the plant's (else
    ``params.simulation.seed``); ``integration`` is None (the plant's own business).
    """
    if plant.sample_time != params.simulation.sample_time:
        raise InputError(f"the plant's sample time {plant.sample_time:g} s differs from the "
                         f"run's {params.simulation.sample_time:g} s ([simulation] "
                         f"sample_time); they must be equal")
    if scenario.open_loop:
        raise InputError(f"scenario {scenario.name}: open-loop segments run on the built-in "
                         f"plant only; allowed through another plant: closed-loop scenarios")
    gains = load_gains(gains) if isinstance(gains, str) else gains
    design = dataclasses.replace(design_params or params, simulation=params.simulation)
    if resolve(controller).joint:          # a joint policy: one law of both cylinders
        recorded = (_Recorded(JointController(controller, gains, design)),)
    else:
        recorded = tuple(_Recorded(Controller(controller, gains, design)) for _ in range(2))
    loop = run_with_plant(plant, recorded[0] if len(recorded) == 1 else recorded, scenario,
                          params.platform.spacing, params.sensors.computation_delay)
    # (samples, cylinders, 4): each recorder's rows side by side
    diag = np.concatenate([np.array(r.rows, dtype=np.float64) for r in recorded], axis=1)
    sig, meas = loop["signals"], loop["meas"]
    own = lambda j, fallback: np.where(np.isnan(sig[:, :, j]), fallback, sig[:, :, j])  # noqa: E731
    return Result(scenario=scenario, controller=controller, gains=gains.name,
                  seed=getattr(plant, "seed", params.simulation.seed), params=params,
                  t=loop["t"], x=own(0, meas[:, :, 0]), v=sig[:, :, 1],
                  p1=own(2, meas[:, :, 1]), p2=own(3, meas[:, :, 2]), spool=sig[:, :, 4],
                  u=loop["u"], x_meas=meas[:, :, 0], p1_meas=meas[:, :, 1],
                  p2_meas=meas[:, :, 2], x_ref=loop["x_ref"], v_ref=loop["v_ref"],
                  surface=diag[:, :, 0], disturbance_estimate=diag[:, :, 1],
                  nodes=diag[:, :, 2], fault=diag[:, :, 3], disturbance=loop["dist"],
                  integration=None)
