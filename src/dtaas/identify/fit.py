"""Least-squares fit of the plant parameters to rig logs (docs/identification.md sec. 2-3).

The residuals are the simulated minus the measured rod positions and chamber pressures of
every shooting window (:mod:`.shooting`), divided by the sensors' noise levels (noise and
quantisation of the prior's ``[sensors]``). ``scipy.optimize.least_squares`` (trust region,
bounds) moves the fitted parameters in scaled coordinates: the logarithm of a positive
quantity (a step of 0.01 is 1 %), the value over a fixed scale for the others. The Jacobian
is by forward differences, its columns computed in threads (the compiled shooting releases
the GIL).

Standard errors come from the Jacobian at the solution, clustered by shooting window
(:func:`_covariance`: residuals within a window share its initial-state error). A parameter whose standard error exceeds its
limit (:data:`PARAMETERS`) is not identifiable from these logs: it is fixed at its prior
value, the reason is kept (its standard error and the fitted parameter it is most correlated
with), and the others are fitted again, until every fitted parameter is within its limit.

The fit starts from the data-driven values of :mod:`.start` (steady speeds at held commands,
static loads) where the logs give them. A round whose weighted residual RMS stays above
:data:`CONVERGED_RMS` noise levels has not converged: the fit ends there, says so
(:meth:`Fit.warning`), and judges no parameter identifiable or not from it.
"""

from __future__ import annotations

import math
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Callable, NamedTuple

import numpy as np
from scipy.optimize import least_squares

from ..errors import InputError
from ..params import Params
from .shooting import Windows, measured, simulate_windows, windows
from .start import initial_values

FIT_WINDOW = 0.5     # s: shortest shooting window of the fit ...
LONGEST_WINDOW = 4.0  # s: ... and the longest, if no steady state comes before
CORRELATED = 0.9     # |correlation| above which a parameter's partner is named in the reason
NULL_EIGENVALUE = 1e-12   # eigenvalues of J^T J below this fraction of the largest: not seen
CONVERGED_RMS = 3.0  # noise levels: a fit whose weighted residual RMS stays above this has
                     # not converged (a local minimum, or a model unlike the plant)


class Parameter(NamedTuple):
    """A fitted parameter: ``table.key``, its scaled coordinate (``log``: ln(value/prior);
    else (value - prior)/``scale`` in the parameter's unit), the bounds of the coordinate's
    value [unit], and the standard error above which it is not identifiable (``limit``,
    relative for ``log``, else [unit])."""
    table: str
    key: str
    log: bool
    scale: float
    lo: float
    hi: float
    limit: float


# The limits are half the recovery tolerances of issue 11 where it sets one, so that a
# fitted value within two standard errors is within the tolerance.
PARAMETERS: tuple[Parameter, ...] = (
    Parameter("valve", "deadzone_lower", False, 1.0, -9.0, -0.01, 0.025),           # V
    Parameter("valve", "deadzone_upper", False, 1.0, 0.01, 9.0, 0.025),             # V
    Parameter("valve", "port_area", True, 1.0, 1e-7, 1e-3, 0.015),                  # m^2
    Parameter("valve", "gradient_ratio", True, 1.0, 0.05, 10.0, 0.02),              # -
    Parameter("supply", "supply_pressure", True, 1.0, 1e6, 5e7, 0.02),              # Pa
    Parameter("friction", "coulomb", True, 1.0, 1.0, 1e5, 0.075),                   # N
    Parameter("friction", "viscous", True, 1.0, 1.0, 1e6, 0.125),                   # N s/m
    Parameter("fluid", "bulk_modulus", True, 1.0, 1e8, 1e10, 0.075),                # Pa
    Parameter("platform", "mass", True, 1.0, 100.0, 2e4, 0.025),                    # kg
    Parameter("platform", "cg_offset", False, 0.1, -0.7, 0.7, 0.01),                # m
    Parameter("valve", "spool_frequency", True, 1.0, 1.0, 1000.0, 0.1),             # Hz
    Parameter("cylinder", "dead_volume_cap", True, 1.0, 1e-6, 1e-2, 0.1),           # m^3
    Parameter("cylinder", "dead_volume_rod", True, 1.0, 1e-6, 1e-2, 0.1),           # m^3
    Parameter("cylinder", "internal_leakage", False, 1e-13, 0.0, 1e-10, 1e-13),     # m^3/(s Pa)
)


def parameter(name: str) -> Parameter:
    """The fitted parameter ``table.key``."""
    return next(p for p in PARAMETERS if f"{p.table}.{p.key}" == name)


def _name(p: Parameter) -> str:
    return f"{p.table}.{p.key}"


def prior_value(prior: Params, p: Parameter) -> float:
    return float(getattr(getattr(prior, p.table), p.key))


def with_values(prior: Params, values: dict[str, float]) -> Params:
    """``prior`` with ``{table.key: value}``; the port relief keeps its ratio to the supply
    pressure (it is not identified), so a fitted supply pressure stays below it."""
    changes: dict[str, dict[str, float]] = {}
    for name, value in values.items():
        table, key = name.split(".")
        changes.setdefault(table, {})[key] = float(value)
    if "supply" in changes:
        ratio = prior.supply.relief_pressure / prior.supply.supply_pressure
        changes["supply"]["relief_pressure"] = changes["supply"]["supply_pressure"] * ratio
    return prior.replace(**changes)


def noise_levels(prior: Params) -> tuple[float, float]:
    """Standard deviations of the position [m] and pressure [Pa] measurements: noise and
    quantisation (a uniform rounding error, step^2/12) of the prior's sensors, floored at
    1 um and 1 kPa."""
    s = prior.sensors
    q = 1.0 if s.quantisation else 0.0
    n = 1.0 if s.noise else 0.0
    lsb = s.pressure_range / (2 ** s.pressure_bits - 1)
    sx = math.sqrt((n * s.position_noise) ** 2 + q * s.position_resolution ** 2 / 12.0)
    sp = math.sqrt((n * s.pressure_noise * s.pressure_range) ** 2 + q * lsb ** 2 / 12.0)
    return max(sx, 1e-6), max(sp, 1e3)


@dataclass
class Estimate:
    """One parameter's outcome: ``value`` [unit] (the prior's if not fitted), its standard
    error [unit] (None if not fitted) and, if not identifiable, the ``reason``."""
    name: str
    unit: str
    prior: float
    value: float
    std_error: float | None
    reason: str | None = None

    @property
    def fitted(self) -> bool:
        return self.reason is None


@dataclass
class Fit:
    """The outcome of :func:`identify`: the fitted plant, the estimates, per-log simulated
    signals and the fit's cost figures."""
    params: Params
    estimates: list[Estimate]
    correlation: np.ndarray            # of the fitted parameters, in the order of estimates
    simulated: list[np.ndarray]        # per log (N, 2, 3), the final fit's windows
    measured: list[np.ndarray]
    residual_rms: dict[str, float]     # per channel, in noise standard deviations
    evaluations: int
    seconds: float
    window: float
    rounds: list[str] = field(default_factory=list)
    start: dict[str, float] = field(default_factory=dict)   # the data-driven start values
    rms: float = float("nan")          # of all weighted residuals, in noise levels

    @property
    def converged(self) -> bool:
        """The residuals are down to the sensor noise (within :data:`CONVERGED_RMS`)."""
        return self.rms <= CONVERGED_RMS

    def warning(self) -> str | None:
        """The one-line warning of a fit that has not converged, else None."""
        if self.converged:
            return None
        return (f"the fit has NOT CONVERGED: the weighted residual RMS is {self.rms:.3g} noise "
                f"levels (at most {CONVERGED_RMS:g} for a fit that explains the logs down to "
                f"the sensor noise): a local minimum, or a model unlike the plant; the values "
                f"and standard errors are not to be trusted, and no parameter was judged "
                f"identifiable or not in the last round")


def _bounds(prior: Params, active: list[Parameter]) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of the scaled coordinates of ``active`` around ``prior``."""
    lo, hi = [], []
    s = prior.supply
    for p in active:
        base = prior_value(prior, p)
        top = p.hi
        if _name(p) == "supply.supply_pressure":   # the relief, at its ratio to the supply
            top = min(top, (1.0 - 1e-6) * s.rated_pressure * s.supply_pressure  # pressure,
                      / s.relief_pressure)                   # stays below the rating
        if p.log:
            lo.append(math.log(p.lo / base))
            hi.append(math.log(top / base))
        else:
            lo.append((p.lo - base) / p.scale)
            hi.append((top - base) / p.scale)
    return np.array(lo), np.array(hi)


def _values(prior: Params, active: list[Parameter], z) -> dict[str, float]:
    """``{table.key: value}`` of the scaled coordinates ``z`` of ``active``."""
    out = {}
    for p, zi in zip(active, z):
        base = prior_value(prior, p)
        out[_name(p)] = base * math.exp(zi) if p.log else base + p.scale * zi
    return out


class _Problem:
    """Residuals and Jacobian of the logs for the fitted parameters ``active``."""

    def __init__(self, logs, prior: Params, active: list[Parameter], window: float,
                 workers: int) -> None:
        self.logs, self.prior, self.active = logs, prior, active
        sx, sp = noise_levels(prior)
        self.win: list[Windows] = [windows(log, window, LONGEST_WINDOW, sx, sp) for log in logs]
        self.meas = [measured(log) for log in logs]
        self.weight = np.array([1.0 / sx, 1.0 / sp, 1.0 / sp])
        self.mask = [np.isfinite(m).all(axis=(1, 2)) for m in self.meas]
        labels, first = [], 0     # the shooting window of each residual (both cylinders, x p1 p2)
        for w, ok in zip(self.win, self.mask):
            of = np.searchsorted(w.start, np.arange(len(ok)), side="right") - 1 + first
            labels.append(np.repeat(of[ok], 6))
            first += len(w.start)
        self.cluster = np.concatenate(labels)
        self.pool = ThreadPoolExecutor(max_workers=workers)
        self.evaluations = 0
        self._cache: tuple[bytes, np.ndarray] | None = None

    def values(self, z: np.ndarray) -> dict[str, float]:
        return _values(self.prior, self.active, z)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return _bounds(self.prior, self.active)

    def plant(self, z: np.ndarray) -> Params:
        return with_values(self.prior, self.values(z))

    def simulate(self, z: np.ndarray) -> list[np.ndarray]:
        params = self.plant(z)
        self.evaluations += 1
        return [simulate_windows(log, params, w) for log, w in zip(self.logs, self.win)]

    def residuals_of(self, sims: list[np.ndarray]) -> np.ndarray:
        return np.concatenate([((s - m) * self.weight)[ok].ravel()
                               for s, m, ok in zip(sims, self.meas, self.mask)])

    def residuals(self, z: np.ndarray) -> np.ndarray:
        key = z.tobytes()
        if self._cache is None or self._cache[0] != key:
            self._cache = (key, self.residuals_of(self.simulate(z)))
        return self._cache[1]

    def jacobian(self, z: np.ndarray) -> np.ndarray:
        r0 = self.residuals(z)
        lo, hi = self.bounds()

        def column(j: int) -> np.ndarray:
            h = 1e-4 if self.active[j].log else 1e-3
            zj = z.copy()
            zj[j] = z[j] + h if z[j] + h <= hi[j] else z[j] - h
            return (self.residuals_of(self.simulate(zj)) - r0) / (zj[j] - z[j])
        return np.column_stack(list(self.pool.map(column, range(len(z)))))


def _covariance(jac: np.ndarray, res: np.ndarray, cluster: np.ndarray) -> np.ndarray:
    """Covariance of the fitted coordinates, clustered by shooting window: ``A^-1 B A^-1``
    with ``A = J^T J`` and ``B`` the sum over windows of ``g g^T``, ``g = J_w^T r_w``
    (scaled by ``W / (W - n)`` for ``W`` windows). Residuals are correlated within a
    window (an error of its initial state lasts through it) and independent between
    windows; for white residuals this is ``s^2 (J^T J)^-1`` with ``s^2 = |r|^2 / (m - n)``."""
    n = jac.shape[1]
    n_win = int(cluster.max()) + 1
    g = np.zeros((n_win, n))
    np.add.at(g, cluster, jac * res[:, None])
    lam, vec = np.linalg.eigh(jac.T @ jac)
    null = lam <= NULL_EIGENVALUE * max(lam.max(), 0.0)
    inv = (vec[:, ~null] / lam[~null]) @ vec[:, ~null].T
    cov = inv @ (g.T @ g) @ inv * (n_win / max(n_win - n, 1))
    # a direction the residuals do not see leaves its parameters undetermined
    undetermined = np.any(np.abs(vec[:, null]) > 1e-6, axis=1)
    cov[undetermined, :] = cov[:, undetermined] = 0.0
    cov[undetermined, undetermined] = np.inf
    return cov


def _solve(prob: _Problem, z0: np.ndarray):
    """``scipy.optimize.least_squares`` (trust region reflective) of ``prob`` from ``z0``."""
    return least_squares(prob.residuals, z0, jac=prob.jacobian, bounds=prob.bounds(),
                         method="trf", x_scale=1.0, xtol=1e-8, ftol=1e-8, max_nfev=60)


def coordinate(prior: Params, p: Parameter, value: float) -> float:
    """The scaled coordinate of ``value`` (see :class:`Parameter`)."""
    base = prior_value(prior, p)
    return math.log(value / base) if p.log else (value - base) / p.scale


def identify(logs, prior: Params | None = None, *, window: float = FIT_WINDOW,
             names: list[str] | None = None, workers: int | None = None,
             progress: Callable[[str], None] | None = None) -> Fit:
    """Fit ``names`` (default: every entry of :data:`PARAMETERS`) to ``logs`` (objects with
    ``t``, ``u``, ``x``, ``p1``, ``p2`` and ``sample_time``, as :class:`dtaas.logs.RigLog`),
    starting from the data-driven values of :func:`.start.initial_values` where the logs
    give them and from the prior plant (default nominal) elsewhere; see the module docstring.
    A round whose weighted residual RMS stays above :data:`CONVERGED_RMS` ends the fit as
    not converged (:attr:`Fit.converged`), without judging identifiability from it."""
    import time
    t0 = time.monotonic()
    prior = prior or Params()
    say = progress or (lambda _m: None)
    if not logs:
        raise InputError("identify: no log given")
    active = [parameter(n) for n in names] if names else list(PARAMETERS)
    reasons: dict[str, str] = {}
    rounds: list[str] = []
    evaluations = 0
    workers = workers or os.cpu_count() or 1
    lo, hi = _bounds(prior, active)
    found, start = initial_values(logs, prior), {}
    for j, p in enumerate(active):
        if _name(p) in found:           # the data-driven start, within the bounds
            z = min(max(coordinate(prior, p, found[_name(p)]), lo[j] + 1e-9), hi[j] - 1e-9)
            start[_name(p)] = _values(prior, [p], [z])[_name(p)]
    z_of = {name: coordinate(prior, parameter(name), value) for name, value in start.items()}
    rest = [p for p in active if _name(p) not in start]
    if start and rest:
        # the parameters without a data-driven start first, the others held at their starts:
        # from the prior's dynamics, the full fit can trade friction for oil stiffness
        say(f"fitting {len(rest)} parameters with the {len(start)} data-driven starts held ...")
        stage = _Problem(logs, with_values(prior, start), rest, window, workers)
        sol = _solve(stage, np.zeros(len(rest)))
        evaluations += stage.evaluations
        stage.pool.shutdown()
        rounds.append(f"start: {len(rest)} parameters without a data-driven start, the "
                      f"others held at their starts: residual RMS "
                      f"{float(np.sqrt(np.mean(sol.fun ** 2))):.3g} noise levels, {sol.nfev} "
                      f"steps")
        say(rounds[-1])
        z_of.update({name: coordinate(prior, parameter(name), value)
                     for name, value in stage.values(sol.x).items()})
    while True:
        prob = _Problem(logs, prior, active, window, workers)
        lo, hi = prob.bounds()
        z0 = np.clip([z_of.get(_name(p), 0.0) for p in active], lo + 1e-9, hi - 1e-9)
        say(f"fitting {len(active)} parameters to {sum(len(lg.t) for lg in logs)} samples "
            f"of {len(logs)} log(s) ...")
        sol = _solve(prob, z0)
        evaluations += prob.evaluations
        jac = prob.jacobian(sol.x)
        res = prob.residuals(sol.x)
        cov = _covariance(jac, res, prob.cluster)
        se = np.sqrt(np.clip(np.diag(cov), 0.0, None))
        d = np.where((se > 0) & np.isfinite(se), se, 1.0)
        corr = np.where(np.isfinite(se)[:, None] & np.isfinite(se)[None, :],
                        cov / np.outer(d, d), 0.0)
        excited = np.linalg.norm(jac, axis=0) > 1e-9 * np.linalg.norm(jac, axis=0).max()
        se_unit = np.array([se[j] if p.log else se[j] * p.scale for j, p in enumerate(active)])
        ratio = se_unit / np.array([p.limit for p in active])
        worst = int(np.argmax(ratio))
        total_rms = float(np.sqrt(np.mean(res ** 2)))
        rounds.append(f"{len(active)} parameters, cost {sol.cost:.6g}, {sol.nfev} steps, "
                      f"residual RMS {total_rms:.3g} noise levels, worst "
                      f"{_name(active[worst])} at {ratio[worst]:.2g} x its limit")
        say(rounds[-1])
        z_of = {_name(p): float(zi) for p, zi in zip(active, sol.x)}
        if ratio[worst] <= 1.0 or len(active) == 1 or total_rms > CONVERGED_RMS:
            break
        p = active[worst]
        others = [(abs(corr[worst, j]), _name(q)) for j, q in enumerate(active) if j != worst]
        partner = max(others)
        unit = "of its value" if p.log else _unit(prior, p)
        shown = f"{100 * se[worst]:.3g} %" if p.log else f"{se_unit[worst]:.3g} {unit}"
        limit = f"{100 * p.limit:.3g} %" if p.log else f"{p.limit:.3g} {unit}"
        reason = f"standard error {shown} above its limit {limit}"
        if not excited[worst]:
            reason = "the logs do not excite it: it has no effect on the simulated signals"
        elif not np.isfinite(se[worst]):
            reason = "its effect on the signals is a combination of the others' (collinear)"
        elif partner[0] > CORRELATED:
            reason += f"; the logs cannot separate it from {partner[1]} (correlation " \
                      f"{partner[0]:.3f})"
        reasons[_name(p)] = reason
        active.pop(worst)
        z_of.pop(_name(p))
    values = prob.values(sol.x)
    params = with_values(prior, values)
    estimates = []
    for p in PARAMETERS:
        name = _name(p)
        base = prior_value(prior, p)
        if name in values:
            j = next(i for i, q in enumerate(active) if _name(q) == name)
            err = values[name] * se[j] if p.log else p.scale * se[j]
            estimates.append(Estimate(name, _unit(prior, p), base, values[name], float(err)))
        elif name in reasons:
            estimates.append(Estimate(name, _unit(prior, p), base, base, None, reasons[name]))
    sims = prob.simulate(sol.x)
    rms = {}
    for c, channel in enumerate(("x", "p1", "p2")):
        sq = [((s[..., c] - m[..., c]) * prob.weight[c])[ok] for s, m, ok in
              zip(sims, prob.meas, prob.mask)]
        rms[channel] = float(np.sqrt(np.mean(np.concatenate([q.ravel() for q in sq]) ** 2)))
    prob.pool.shutdown()
    return Fit(params=params, estimates=estimates, correlation=corr, simulated=sims,
               measured=prob.meas, residual_rms=rms, evaluations=evaluations + 1,
               seconds=time.monotonic() - t0, window=window, rounds=rounds, start=start,
               rms=total_rms)


def _unit(prior: Params, p: Parameter) -> str:
    return type(getattr(prior, p.table)).__dataclass_fields__[p.key].metadata["unit"]
