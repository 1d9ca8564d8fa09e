"""Data-driven start of the fit (docs/identification.md sec. 2): cheap estimates from the
logs' steady states, so that the least-squares fit starts near the plant and not at the
prior (whose dead zone may be 1 V off: the fit then stays in a local minimum where the
simulated rod does not move at the levels where the measured one does).

- **Moves at a constant command** (open-loop levels held :data:`SHORTEST_LEVEL` or longer):
  the speed from a straight line through the positions of the level's last
  :data:`TAIL_SHARE`, the mean chamber pressures there. At a steady speed the cap flow is
  ``A1 v = k_f o(u) g(dp)`` with the opening ``o(u) = (u - u_vs)/(u_lim - u_vs)`` (extending;
  ``(u_vr - u)/(u_lim + u_vr)`` retracting) and ``g`` the orifice's pressure function
  (:func:`dtaas.plant.model.orifice_flow`), so ``A1 v / g(dp)`` is a straight line in ``u``
  that crosses zero at the breakpoint, in each direction. Retracting, the cap drains to tank
  (``dp = p1 - p_t``: no supply pressure), which gives the flow gain ``k_f``; extending,
  ``p_s - p1`` then gives the supply pressure, and the rod side (``B -> T``, ``A2 v = m k_f
  o(u) g(p2 - p_t)``) the gradient ratio ``m``.
- **Static loads**: at rest (the steady samples of :func:`.shooting.quiet_samples`) the rod
  force ``A1 p1 - A2 p2`` carries the platform's load ``G_i`` (median over the rests: the
  friction that holds a rod at rest has either sign); ``G1 + G2`` gives the mass, ``G1 - G2``
  the centre of gravity (:func:`dtaas.plant.layout.platform_matrices`).
- **Friction**: at a steady speed ``A1 p1 - A2 p2 - G_i = F_C sign(v) + b v``, a linear
  least-squares fit over the levels whose speed is beyond :data:`STRIBECK_MULTIPLE` Stribeck
  velocities.

An estimate the logs do not support (too few levels, a non-physical value) is left out: that
parameter starts from the prior. Every estimate is a start only; the fit decides.
"""

from __future__ import annotations

import math

import numpy as np

from ..params import Params
from ..plant.layout import platform_matrices
from .shooting import quiet_samples

SHORTEST_LEVEL = 0.2     # s: a held open-loop command this long reaches a steady speed ...
TAIL_SHARE = 0.4         # ... over its last 40 % (the spool and the oil springs have settled)
MOVING_SPEED = 1e-3      # m/s: a level moves the rod faster than this (5 x the creep of a
                         # closed valve through its null and internal leakage)
WELL_OPEN = 0.15         # share of the range of extending levels beyond the breakpoint that
                         # the supply pressure and the gradient ratio are estimated from
NEAREST = 3              # moving levels nearest to 0 V the breakpoints are extrapolated from
STRIBECK_MULTIPLE = 3.0  # friction from speeds beyond this many Stribeck velocities


def held_levels(log, i: int) -> list[tuple[float, float, float, float]]:
    """(u [V], v [m/s], p1 [Pa], p2 [Pa]) of cylinder ``i`` at every non-zero command held
    :data:`SHORTEST_LEVEL` or longer (an open-loop level), over the level's tail."""
    shortest = max(int(round(SHORTEST_LEVEL / log.sample_time)), 10)
    u = log.u[:, i]
    edges = np.flatnonzero(np.diff(u) != 0.0) + 1
    starts, stops = np.r_[0, edges], np.r_[edges, len(u)]
    out = []
    for a, b in zip(starts, stops):
        if b - a < shortest or u[a] == 0.0:
            continue
        lo = b - max(int(TAIL_SHARE * (b - a)), 2)
        speed = np.polyfit(log.t[lo:b] - log.t[lo], log.x[lo:b, i], 1)[0]
        out.append((float(u[a]), float(speed), float(log.p1[lo:b, i].mean()),
                    float(log.p2[lo:b, i].mean())))
    return out


def _orifice(dp: np.ndarray, p_cr: float) -> np.ndarray:
    """The orifice's pressure function ``dp / (dp^2 + p_cr^2)^(1/4)`` (``dp`` floored at 0)."""
    dp = np.maximum(dp, 0.0)
    return dp / np.sqrt(np.sqrt(dp * dp + p_cr * p_cr))


def _line(u: np.ndarray, y: np.ndarray, speed: np.ndarray) -> tuple[float, float] | None:
    """The zero crossing [V] of the straight line through the :data:`NEAREST` moving levels
    (speed beyond :data:`MOVING_SPEED`) nearest to 0 V, and the slope of ``y`` over all
    moving levels; None with too few of them. ``A1 v / g(dp)`` bends a little over the
    whole command range, so the breakpoint comes from the levels next to it."""
    moving = np.abs(speed) > MOVING_SPEED
    levels = np.unique(np.abs(u[moving]))
    if len(levels) < NEAREST:
        return None
    near = moving & (np.abs(u) <= levels[NEAREST - 1])
    slope, offset = np.polyfit(u[near], y[near], 1)
    if slope == 0.0:
        return None
    return float(-offset / slope), float(np.polyfit(u[moving], y[moving], 1)[0])


def initial_values(logs, prior: Params) -> dict[str, float]:
    """Start values ``{table.key: value}`` estimated from ``logs`` (see the module docstring);
    only those the logs support."""
    from .fit import noise_levels
    v, c, s = prior.valve, prior.cylinder, prior.supply
    a1, a2, limit, p_cr = c.area_cap, c.area_rod, v.command_limit, v.transition_pressure
    rows = []
    for log in logs:
        for i in range(2):
            rows += [(i, *r) for r in held_levels(log, i)]
    out: dict[str, float] = {}
    lvl = np.array(rows, dtype=float).reshape(-1, 5)
    cyl, u, speed, p1, p2 = lvl.T
    ext, ret = (u > 0) & (speed > 0), (u < 0) & (speed < 0)
    # retracting: A1 |v| = k_f (u_vr - u)/(u_lim + u_vr) g(p1 - p_t)
    down = _line(u[ret], a1 * -speed[ret] / np.maximum(
        _orifice(p1[ret] - s.tank_pressure, p_cr), 1.0), speed[ret])
    gain = None
    if down and -limit < down[0] < 0.0:
        out["valve.deadzone_lower"] = down[0]
        gain = -down[1] * (limit + down[0])
        out["valve.port_area"] = v.port_area * gain / v.flow_gain(prior.fluid)
    # extending: A1 v = k_f (u - u_vs)/(u_lim - u_vs) g(p_s - p1), at the prior p_s
    up = _line(u[ext], a1 * speed[ext] / np.maximum(
        _orifice(s.supply_pressure - p1[ext], p_cr), 1.0), speed[ext])
    if up and 0.0 < up[0] < limit:
        out["valve.deadzone_upper"] = b = up[0]
        # well open (small errors of the breakpoint matter less): the supply and rod drops
        moving = ext & (u - b > WELL_OPEN * (u[ext].max() - b))
        if gain and moving.any():
            opening = gain * (u[moving] - b) / (limit - b)
            # g(dp) ~ sqrt(dp) well above p_cr
            out["supply.supply_pressure"] = float(np.median(
                p1[moving] + (a1 * speed[moving] / opening) ** 2))
            out["valve.gradient_ratio"] = float(np.median(
                a2 * speed[moving] / (opening * _orifice(p2[moving] - s.tank_pressure, p_cr))))
    # static loads at rest -> mass and centre of gravity
    sx, sp = noise_levels(prior)
    force = [[], []]
    for log in logs:
        rest = quiet_samples(log, sx, sp)
        for i in range(2):
            force[i].append(a1 * log.p1[rest, i] - a2 * log.p2[rest, i])
    loads = [np.concatenate(f) for f in force]
    pl = prior.platform
    if all(len(f) for f in loads):
        g1, g2 = (float(np.median(f)) for f in loads)
        mass = (g1 + g2) / pl.gravity - 2.0 * c.piston_mass
        if mass > 0.0:
            out["platform.mass"] = mass
            out["platform.cg_offset"] = (g1 - g2) * pl.spacing / (2.0 * mass * pl.gravity)
        # friction at speed: F - G_i = F_C sign(v) + b v
        start = prior.replace(platform={k: out[f"platform.{k}"] for k in ("mass", "cg_offset")
                                        if f"platform.{k}" in out})
        g = np.array(platform_matrices(start)[3:])
        fast = np.abs(speed) > STRIBECK_MULTIPLE * prior.friction.stribeck_velocity
        if len(np.unique(np.sign(speed[fast]))) == 2 and fast.sum() >= 3:
            rhs = a1 * p1[fast] - a2 * p2[fast] - g[cyl[fast].astype(int)]
            design = np.column_stack([np.sign(speed[fast]), speed[fast]])
            (coulomb, viscous), *_ = np.linalg.lstsq(design, rhs, rcond=None)
            if coulomb > 0.0:
                out["friction.coulomb"] = float(coulomb)
            if viscous > 0.0:
                out["friction.viscous"] = float(viscous)
    return {k: float(x) for k, x in out.items() if math.isfinite(x)}
