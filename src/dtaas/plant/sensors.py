"""Sensor model: position and chamber pressures with noise, quantisation and range.

Noise is drawn once per run from a seeded NumPy generator (common random numbers: the same
seed gives every controller the same noise), then the compiled loop adds and quantises it.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..params import Params
from .layout import (D_SENSOR_DROPOUT, D_SENSOR_NOISE, D_SENSOR_OFFSET, D_SENSOR_STUCK,
                     N_CYL_STATE, P1, P2, X)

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


@njit(cache=True, error_model="numpy")
def _quantise(value, step, on):
    return math.floor(value / step + 0.5) * step if on else value


@njit(cache=True, error_model="numpy")
def measure_position(x, noise, offset, sn):
    """Measured rod position [m]."""
    return _quantise(x + noise + offset, sn[SN_POS_RES], sn[SN_QUANT] != 0.0)


@njit(cache=True, error_model="numpy")
def measure_pressure(p, noise, sn):
    """Measured chamber pressure [Pa], clipped to the sensor range 0 .. full scale."""
    v = min(max(p + noise, 0.0), sn[SN_P_RANGE])
    return _quantise(v, sn[SN_P_LSB], sn[SN_QUANT] != 0.0)


@njit(cache=True, error_model="numpy")
def measure_cylinders(y, noise_x, noise_p, dist, sn, out):
    """Fill ``out`` (2, 3) with the measured position [m] and pressures [Pa] of both cylinders.

    ``noise_x`` (2,), ``noise_p`` (2, 2) are this sample's nominal noise, ``dist`` (2, N_DIST)
    its disturbance and fault channels: noise bursts scale the noise, a dropout makes the
    position NaN, a stuck sensor repeats ``out``'s previous content (the last reading).
    """
    for i in range(2):
        if dist[i, D_SENSOR_STUCK] != 0.0:
            continue
        o = i * N_CYL_STATE
        gain = 1.0 + dist[i, D_SENSOR_NOISE]
        out[i, 0] = measure_position(y[o + X], gain * noise_x[i], dist[i, D_SENSOR_OFFSET], sn)
        if dist[i, D_SENSOR_DROPOUT] != 0.0:
            out[i, 0] = math.nan
        out[i, 1] = measure_pressure(y[o + P1], gain * noise_p[i, 0], sn)
        out[i, 2] = measure_pressure(y[o + P2], gain * noise_p[i, 1], sn)
