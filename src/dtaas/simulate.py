"""Sampled-data closed loop: 1 kHz zero-order hold, one-sample computation delay, the truth
model integrated over each sample (docs/model.md sec. 8). The whole loop is one compiled kernel.

Per sample ``k`` (``t_k = k Ts`` from an integer counter): measure the state, run each
cylinder's controller, hold the command (the previous sample's with the computation delay)
while the plant is integrated to ``t_k+1`` (:mod:`dtaas.plant.integrate`: adaptive
Dormand-Prince 5(4) by default, or fixed RK4 substeps).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
from numba import njit

from .control.design import pack_design
from .control.gains import GainSet, load_gains
from .control.kernel import controller_step, plugin_step
from .control.layout import S_DHAT, S_FAULT_CODE, S_NODES, S_SURFACE
from .control.layout import N_STATE as N_CSTATE
from .control.plugins import ControllerSpec, compiled_update, resolve
from .errors import InputError, SimulationError
from .params import Params
from .plant.equilibrium import equilibrium_state
from .plant.integrate import (INTEGRATORS, N_STATS, N_WORK, absolute_tolerances, advance,
                              failure_message)
from .plant.layout import N_CYL_STATE, N_STATE, P1, P2, V, X, XV, pack
from .plant.sensors import draw_noise, measure_cylinders, pack_sensors
from .scenario import Scenario

N_DIAG = 4   # surface [m], disturbance estimate [m/s], node count, fault code


@njit(cache=True, error_model="numpy")
def same_disturbances(a, b):
    """Two (2, N_DIST) disturbance rows are equal, entry by entry."""
    for i in range(a.shape[0]):
        for j in range(a.shape[1]):
            if a[i, j] != b[i, j]:
                return False
    return True


@njit(cache=True, error_model="numpy")
def closed_loop(kind, gains, design, law, law_gains, law_states, k, sn, y0, x_ref, v_ref, dist, noise_x, noise_p,
                segment, command, safe_stroke, method, n_sub, rtol, atol, ts, delay, out_y,
                out_u, out_meas, out_diag, stats):
    """Run the loop over ``len(x_ref)`` samples; fill the (N, ...) output arrays in place.

    ``gains``/``design`` are (2, ...) per cylinder; ``law`` is None for a built-in ``kind``,
    else a compiled plugin's update (:func:`dtaas.control.plugins.compiled_update`) with its
    gains ``law_gains`` (2, n) [SI] and ``law_states`` state entries; ``out_y[k]`` is the state at ``t_k``,
    ``out_u[k]`` the command applied over ``[t_k, t_k+1)``; ``stats`` counts the plant's
    derivative evaluations, accepted and rejected steps. Open-loop segments
    (:meth:`dtaas.scenario.Scenario.open_loop_samples`; zero-length arrays: none) play
    ``command`` [V] instead of the controller while the measured position stays inside the
    segment's ``safe_stroke`` [m]; the controller takes the cylinder back from a fresh state.
    Returns the number of samples run: less than ``len(x_ref)`` if the plant integration
    failed in the last of them.
    """
    n = x_ref.shape[0]
    st = np.zeros((2, N_CSTATE))
    law_st = np.zeros((2, law_states))
    playing = np.zeros(2, np.int64)     # the segment each cylinder plays now (0: none)
    ended = np.zeros(2, np.int64)       # the last segment a cylinder left by its safe stroke
    y = y0.copy()
    work = np.empty((N_WORK, N_STATE))
    u_new = np.zeros(2)
    u_held = np.zeros(2)
    step = np.array([ts])
    meas = np.zeros((2, 3))
    for kk in range(n):
        measure_cylinders(y, noise_x[kk], noise_p[kk], dist[kk], sn, meas)
        for i in range(2):
            out_meas[kk, i, 0], out_meas[kk, i, 1], out_meas[kk, i, 2] = (meas[i, 0],
                                                                          meas[i, 1], meas[i, 2])
            seg = segment[kk, i] if segment.shape[0] > 0 else 0
            if seg > 0 and seg != ended[i]:
                lo, hi = safe_stroke[seg - 1, 0], safe_stroke[seg - 1, 1]
                if lo <= meas[i, 0] <= hi:
                    playing[i] = seg
                else:
                    ended[i] = seg
            if playing[i] > 0 and (seg != playing[i] or seg == ended[i]):
                playing[i] = 0
                st[i, :] = 0.0           # the controller starts afresh, as at the run's start
                law_st[i, :] = 0.0
            if playing[i] > 0:
                u_new[i] = command[kk, i]
            elif law is not None:
                u_new[i] = plugin_step(law, st[i], law_st[i], gains[i], law_gains[i],
                                       design[i], meas[i, 0], meas[i, 1], meas[i, 2],
                                       x_ref[kk, i], v_ref[kk, i], ts)
            else:
                u_new[i] = controller_step(kind, st[i], gains[i], design[i], meas[i, 0],
                                           meas[i, 1], meas[i, 2], x_ref[kk, i], v_ref[kk, i],
                                           ts)
            out_diag[kk, i, 0] = st[i, S_SURFACE]
            out_diag[kk, i, 1] = st[i, S_DHAT]
            out_diag[kk, i, 2] = st[i, S_NODES]
            out_diag[kk, i, 3] = st[i, S_FAULT_CODE]
        if not delay:
            u_held[0], u_held[1] = u_new[0], u_new[1]
        out_y[kk] = y
        out_u[kk, 0], out_u[kk, 1] = u_held[0], u_held[1]
        same_dist = kk > 0 and same_disturbances(dist[kk], dist[kk - 1])
        if not advance(method, y, u_held, dist[kk], k, ts, n_sub, rtol, atol, step, work,
                       stats, same_dist):
            return kk
        if delay:
            u_held[0], u_held[1] = u_new[0], u_new[1]
    return n


class IntegrationStats(NamedTuple):
    """What the plant integration of one run cost: derivative evaluations, steps taken."""
    evaluations: int
    accepted: int
    rejected: int


@dataclass(frozen=True)
class Result:
    """One closed-loop run: arrays (N, 2) per cylinder [front, rear], SI units.

    ``x``, ``p1``, ``p2`` are the true states at ``t_k``; ``x_meas``, ``p1_meas``, ``p2_meas``
    what the sensors read then (noise, quantisation, faults); ``u`` the command applied over
    ``[t_k, t_k+1)``. ``fault`` holds the controller's fault code per sample (0: none; names in
    ``dtaas.control.layout.FAULT_NAMES``); ``integration`` what the plant integration cost.
    """
    scenario: Scenario
    controller: str
    gains: str
    seed: int
    params: Params
    t: np.ndarray
    x: np.ndarray
    v: np.ndarray
    p1: np.ndarray
    p2: np.ndarray
    spool: np.ndarray
    u: np.ndarray
    x_meas: np.ndarray
    p1_meas: np.ndarray
    p2_meas: np.ndarray
    x_ref: np.ndarray
    v_ref: np.ndarray
    surface: np.ndarray
    disturbance_estimate: np.ndarray
    nodes: np.ndarray
    fault: np.ndarray
    disturbance: np.ndarray = field(repr=False)
    integration: IntegrationStats | None = None

    @property
    def error(self) -> np.ndarray:
        """Tracking error ``e = x - x_ref`` [m] (paper eq. 21)."""
        return self.x - self.x_ref


@dataclass(frozen=True)
class LoopInputs:
    """Everything the kernel needs for one run, prepared once (shared with the batch runner)."""
    k: np.ndarray
    sn: np.ndarray
    y0: np.ndarray
    t: np.ndarray
    x_ref: np.ndarray
    v_ref: np.ndarray
    dist: np.ndarray
    noise_x: np.ndarray
    noise_p: np.ndarray
    segment: np.ndarray        # open-loop segments (Scenario.open_loop_samples)
    command: np.ndarray
    safe_stroke: np.ndarray


def prepare(scenario: Scenario, params: Params, seed: int | None = None) -> LoopInputs:
    """Sample the scenario and draw the noise for a run on the plant ``params``."""
    ts = params.simulation.sample_time
    t, x_ref, v_ref = scenario.sampled_references(ts, params.platform.spacing)
    seed = params.simulation.seed if seed is None else seed
    noise_x, noise_p = draw_noise(params, len(t), seed)
    segment, command, safe_stroke = scenario.open_loop_samples(t)
    return LoopInputs(k=pack(params), sn=pack_sensors(params),
                      y0=equilibrium_state(params, x_ref[0, 0], x_ref[0, 1]), t=t,
                      x_ref=np.ascontiguousarray(x_ref), v_ref=np.ascontiguousarray(v_ref),
                      dist=scenario.disturbance_samples(t), noise_x=noise_x, noise_p=noise_p,
                      segment=segment, command=command, safe_stroke=safe_stroke)


class PluginArgs(NamedTuple):
    """A compiled plugin in the loop: its C update (:func:`dtaas.control.plugins.
    compiled_update`), its gains (2, n) per cylinder [SI] and its state size."""
    update: Any
    gains: np.ndarray
    n_state: int


def plugin_args(spec: ControllerSpec, gains: GainSet) -> PluginArgs | None:
    """What :func:`run_prepared` needs of a compiled plugin (None for a built-in)."""
    if spec.form != "compiled":
        return None
    g = gains.law_gains(spec)
    return PluginArgs(compiled_update(spec), np.stack([g, g]), spec.n_state)


def run_prepared(inputs: LoopInputs, kind: int, gains: np.ndarray, design: np.ndarray,
                 params: Params, plugin: PluginArgs | None = None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, IntegrationStats]:
    """Run the compiled loop (a compiled ``plugin``'s law, else the built-in ``kind``);
    returns the (y, u, meas, diag) arrays and the integration cost.

    Raises :class:`SimulationError` if the plant cannot be integrated (a non-finite state).
    """
    n = len(inputs.t)
    out_y = np.empty((n, N_STATE))
    out_u = np.empty((n, 2))
    out_meas = np.empty((n, 2, 3))
    out_diag = np.empty((n, 2, N_DIAG))
    stats = np.zeros(N_STATS, dtype=np.int64)
    sim = params.simulation
    law, law_gains, law_states = plugin or (None, np.zeros((2, 0)), 0)
    done = closed_loop(kind, np.ascontiguousarray(gains), np.ascontiguousarray(design), law,
                       np.ascontiguousarray(law_gains), law_states,
                       inputs.k, inputs.sn, inputs.y0, inputs.x_ref, inputs.v_ref, inputs.dist,
                       inputs.noise_x, inputs.noise_p, inputs.segment, inputs.command,
                       inputs.safe_stroke, INTEGRATORS[sim.integrator],
                       sim.substeps, sim.rtol, absolute_tolerances(), sim.sample_time,
                       params.sensors.computation_delay, out_y, out_u, out_meas, out_diag,
                       stats)
    if done < n:
        raise SimulationError(failure_message(f"t = {inputs.t[done]:.4f} s", sim.integrator))
    return out_y, out_u, out_meas, out_diag, IntegrationStats(*(int(c) for c in stats))


def simulate(scenario: Scenario, controller: str = "asmc", *, params: Params | None = None,
             gains: GainSet | str = "paper", design_params: Params | None = None,
             seed: int | None = None) -> Result:
    """Run one controller on both cylinders of the plant ``params`` through ``scenario``.

    ``design_params`` are what the controllers believe (default: the same as the plant);
    ``seed`` overrides ``params.simulation.seed`` for the sensor noise.
    """
    params = params or Params()
    design_params = design_params or params
    gains = load_gains(gains) if isinstance(gains, str) else gains
    spec = resolve(controller)
    if spec.form == "python":
        return _simulate_python(scenario, spec, params, gains, design_params, seed)
    inputs = prepare(scenario, params, seed)
    # the controllers' beliefs, sampled at the loop's rate (watchdog times -> samples)
    g = gains.vector(spec.name, dataclasses.replace(design_params,
                                                    simulation=params.simulation))
    d = pack_design(design_params)
    y, u, meas, diag, cost = run_prepared(inputs, spec.kind, np.stack([g, g]),
                                          np.stack([d, d]), params, plugin_args(spec, gains))
    cols = lambda j: y[:, j::N_CYL_STATE]   # noqa: E731 - (N, 2) view of one state
    return Result(scenario=scenario, controller=spec.name, gains=gains.name,
                  seed=params.simulation.seed if seed is None else seed, params=params,
                  t=inputs.t, x=cols(X), v=cols(V), p1=cols(P1), p2=cols(P2), spool=cols(XV),
                  u=u, x_meas=meas[:, :, 0], p1_meas=meas[:, :, 1],
                  p2_meas=meas[:, :, 2], x_ref=inputs.x_ref, v_ref=inputs.v_ref,
                  surface=diag[:, :, 0], disturbance_estimate=diag[:, :, 1],
                  nodes=diag[:, :, 2], fault=diag[:, :, 3], disturbance=inputs.dist,
                  integration=cost)


def _simulate_python(scenario: Scenario, spec: ControllerSpec, params: Params, gains: GainSet,
                     design_params: Params, seed: int | None) -> Result:
    """A Python plugin's run: sample by sample through :mod:`dtaas.interface` on the
    built-in plant, which gives the compiled loop's run bit for bit for the same law."""
    from .interface import HydraulicPlant, simulate_with_plant
    if scenario.open_loop:
        raise InputError(f"scenario {scenario.name}: open-loop segments run in the compiled "
                         f"loop; {spec.name!r} is a Python plugin (allowed: built-in or "
                         f"compiled controllers)")
    n = len(scenario.sampled_references(params.simulation.sample_time,
                                        params.platform.spacing)[0])
    return simulate_with_plant(HydraulicPlant(params, seed, n), scenario, spec.name,
                               params=params, gains=gains, design_params=design_params)
