"""Sensor model: position and chamber pressures with noise, quantisation and range.

Noise is drawn once per run from a seeded NumPy generator (common random numbers: the same
seed gives every controller the same noise), then the compiled loop adds and quantises it.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..params import Params

SN_POS_RES, SN_P_RANGE, SN_P_LSB, SN_QUANT = range(4)
N_SENSOR = 4


def pack_sensors(params: Params) -> np.ndarray:
    s = params.sensors
    v = np.zeros(N_SENSOR)
    v[SN_POS_RES] = s.position_resolution
    v[SN_P_RANGE] = s.pressure_range
    v[SN_P_LSB] = s.pressure_range / (2 ** s.pressure_bits - 1)
    v[SN_QUANT] = 1.0 if s.quantisation else 0.0
    return v


def draw_noise(params: Params, n_samples: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Position noise (N, 2) [m] and pressure noise (N, 2, 2) [Pa]; zeros if noise is off."""
    s = params.sensors
    if not s.noise:
        return np.zeros((n_samples, 2)), np.zeros((n_samples, 2, 2))
    rng = np.random.default_rng(seed)
    pos = rng.standard_normal((n_samples, 2)) * s.position_noise
    pres = rng.standard_normal((n_samples, 2, 2)) * (s.pressure_noise * s.pressure_range)
    return pos, pres


@njit(cache=True)
def _quantise(value, step, on):
    return math.floor(value / step + 0.5) * step if on else value


@njit(cache=True)
def measure_position(x, noise, offset, sn):
    """Measured rod position [m]."""
    return _quantise(x + noise + offset, sn[SN_POS_RES], sn[SN_QUANT] != 0.0)


@njit(cache=True)
def measure_pressure(p, noise, sn):
    """Measured chamber pressure [Pa], clipped to the sensor range 0 .. full scale."""
    v = min(max(p + noise, 0.0), sn[SN_P_RANGE])
    return _quantise(v, sn[SN_P_LSB], sn[SN_QUANT] != 0.0)
