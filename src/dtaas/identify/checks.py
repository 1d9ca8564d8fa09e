"""What ``identify`` and ``replay`` need of a rig log beyond the rules of
:func:`dtaas.logs.read_log` (docs/logs.md, "What identify and replay check"): the model's
sample time, enough samples for the shooting windows, and the sign convention of the valve
commands. Each is cheap and fails at once, with one line that says what to change."""

from __future__ import annotations

from ..errors import InputError
from ..logs import check_sample_time
from ..params import Params
from ..plant.layout import CYLINDERS
from .shooting import LOCAL_SAMPLES
from .start import MOVING_SPEED, held_levels

MIN_SAMPLES = 10 * LOCAL_SAMPLES     # the fewest samples identify or replay works from


def check_logs(logs, params: Params) -> None:
    """Refuse (one line) a log of ``logs`` (:class:`dtaas.logs.RigLog`) that the model
    ``params`` cannot be fitted to or replayed on: not at its sample time (t in ms, a
    decimated log), too short, or with a valve of reversed polarity (:func:`check_polarity`)."""
    for log in logs:
        check_sample_time(log, params.simulation.sample_time)
        if len(log.t) < MIN_SAMPLES:
            raise InputError(f"{log.source}: {len(log.t)} samples are too few to identify "
                             f"or replay from; need at least {MIN_SAMPLES}")
        check_polarity(log, params)


def check_polarity(log, params: Params) -> None:
    """Refuse a log in which a rod moves against its command on most of its open-loop
    levels beyond the dead zone of ``params`` (:func:`.start.held_levels`, faster than
    :data:`.start.MOVING_SPEED`): a positive command extends the rod (docs/logs.md), so the
    valve's polarity or the command's sign is reversed. A log without such levels (closed
    loop only) is not judged."""
    valve = params.valve
    for i, cyl in enumerate(CYLINDERS):
        moving = [(u, v) for u, v, *_ in held_levels(log, i)
                  if not valve.deadzone_lower <= u <= valve.deadzone_upper
                  and abs(v) > MOVING_SPEED]
        against = [(u, v) for u, v in moving if (u > 0.0) != (v > 0.0)]
        if 2 * len(against) > len(moving):
            u, v = against[0]
            raise InputError(f"{log.source}: the {cyl} rod moves against its command on "
                             f"{len(against)} of {len(moving)} open-loop levels beyond the "
                             f"dead zone ({u:+.3g} V held, {v * 1e3:+.3g} mm/s); a positive "
                             f"{cyl}_u must extend the rod (docs/logs.md): the valve's "
                             f"polarity or the sign of {cyl}_u is reversed")
