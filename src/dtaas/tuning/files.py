"""Gain files: verification of a tuned set and the file that says how it was made."""

from __future__ import annotations

import datetime
import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any


from ..control.gains import SCHEMA, GainSet, load_gains
from ..control.plugins import resolve
from ..errors import InputError
from ..params import Params, read_toml
from . import setup
from .setup import (CHATTER_MAX_V, CONTROLLERS, DEFAULT_SEED, DETUNED_MAX_ALLOW_M,
                    DETUNED_MAX_RATIO, FIXED_NOTES, GM_MIN_DB, PM_MIN_DEG,
                    ROBUST_CHATTER_MAX_V, ROBUST_DRAWS, ROBUST_PLANTS, ROBUST_SCENARIOS,
                    TAIL_DRAW, TAIL_PLANTS, TAIL_POOL, TAIL_SCENARIOS)
from .scenarios import TUNING_SCENARIOS
from .objective import Evaluation, PointMargins, design_margins, evaluate, file_keys


# ------------------------------------------------------------------------------ gain file

def _fmt(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int) or (isinstance(v, float) and v.is_integer() and abs(v) < 1e6):
        return f"{float(v):.1f}" if isinstance(v, float) else str(v)
    return f"{v:.6g}"


def gain_file_text(values: dict[str, dict[str, Any]], header: list[str],
                   tuned: dict[str, set[str]] | None = None,
                   description: str = "", method: str = "") -> str:
    """A complete gain file: every section and key of the schema, then a table per plugin in
    ``values`` (every declared gain), with unit comments."""
    tuned = tuned or {}
    lines = [f"# {h}" if h else "#" for h in header]
    # a JSON string is a valid TOML basic string, whatever quotes the text holds
    lines += [f"description = {json.dumps(description)}", f"method = {json.dumps(method)}", ""]
    units = {section: {key: spec.unit for key, spec in schema.items()}
             for section, schema in SCHEMA.items()}
    units.update({name: {g.name: g.unit for g in resolve(name).gains} for name in values
                  if name not in SCHEMA})
    for section, keys in units.items():
        lines.append(f"[{section}]")
        for key, unit in keys.items():
            tag = "tuned" if key in tuned.get(section, set()) else "fixed"
            text = f"{key} = {_fmt(values[section][key])}"
            lines.append(f"{text:<27} # {unit} ({tag})")
        lines.append("")
    return "\n".join(lines)


def write_gain_file(path: str | Path, values: dict[str, dict[str, Any]], header: list[str],
                    *, tuned: dict[str, set[str]] | None = None, description: str = "",
                    method: str = "", overwrite: bool = False) -> Path:
    """Write a gain file; refuses to replace an existing file unless ``overwrite``.

    The text is validated (read back as a gain set) before anything is written, and written
    to a temporary file beside ``path`` that replaces it in one step: an interrupted write
    leaves the earlier file (or none), never half a file.
    """
    import os
    import tempfile
    import tomllib
    from ..control.gains import _validate
    path = Path(path)
    if path.exists() and not overwrite:
        raise InputError(f"gain file {path}: exists; pass overwrite=True (CLI: --overwrite) "
                         f"to replace it")
    text = gain_file_text(values, header, tuned, description, method)
    _validate(tomllib.loads(text), f"gain file {path}")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


# The mark of a gain file whose tuned gains do not meet every constraint (written only when
# asked for: allow_violations, CLI --allow-violations): its method text ends in NOT_MET and,
# per such controller, "<controller> [<constraint>, ...]", "; " between them. dtaas export
# reads it (constraints_not_met) and refuses those gains unless told to accept them.
NOT_MET = "constraints NOT met by: "


class ConstraintsNotMet(Exception):
    """Tuned gains that do not meet every constraint: nothing written. ``violated``:
    ``{controller: [constraint, ...]}`` (the keys of :attr:`Evaluation.violations`)."""

    def __init__(self, path: Path, violated: dict[str, list[str]]) -> None:
        self.path, self.violated = path, violated
        super().__init__(f"gain file {path}: not written; the tuned gains do not meet every "
                         f"constraint ({violation_text(violated, 4)}); pass allow_violations=True "
                         f"(CLI: --allow-violations) to write them marked as such")


def violation_text(violated: dict[str, list[str]], most: int | None = None) -> str:
    """``asmc [phase margin, gain margin]; pid [...]``: the constraints each controller
    misses, as the mark (:data:`NOT_MET`) writes them; with ``most``, at most that many per
    controller and how many more (for a one-line message)."""
    def listed(v: list[str]) -> str:
        if most is None or len(v) <= most:
            return ", ".join(v)
        return f"{', '.join(v[:most])} and {len(v) - most} more"
    return "; ".join(f"{c} [{listed(v)}]" for c, v in violated.items())


def constraints_not_met(path: str | Path) -> dict[str, list[str]]:
    """``{controller: [constraint, ...]}``: the tuned gains a gain file is marked as missing
    constraints (:data:`NOT_MET` in its method text); empty for a file without the mark."""
    method = read_toml(Path(path), "gain").get("method", "")
    _, mark, marked = method.rpartition(NOT_MET)
    return {c: v.split(", ") for c, v in re.findall(r"(\S+) \[([^\]]*)\]", marked)} \
        if mark else {}


def write_tuned_set(path: str | Path, values: dict[str, dict[str, Any]], *, budget: int,
                    seed: int, command: str, params: Params | None = None,
                    design: Params | None = None, overwrite: bool = False,
                    tuned: tuple[str, ...] = CONTROLLERS,
                    allow_violations: bool = False) -> Path:
    """Verify a tuned gain table and write it as a gain file whose header states the method,
    the constraints met and ``command``, the command that regenerates it; the keys of the
    ``tuned`` controllers are marked tuned, the others fixed.

    If a ``tuned`` controller's gains miss a constraint, :class:`ConstraintsNotMet` is raised
    and nothing is written, unless ``allow_violations``: then the file is written with a
    header that says so and the mark :data:`NOT_MET` in its method text.
    """
    path = Path(path)
    plugins = tuple(c for c in values if c not in SCHEMA)
    ver = verify(GainSet("tuned", values), (*CONTROLLERS, *plugins), seed=seed, params=params,
                 design=design)
    violated = {c: list(ver[c].evaluation.violations) for c in tuned
                if not ver[c].evaluation.feasible}
    if violated and not allow_violations:
        raise ConstraintsNotMet(path, violated)
    spent, note = _evaluations(budget)
    method = (f"differential evolution, {spent} evaluations per controller{note}, seed {seed}, "
              f"constraints PM>=45 deg, GM>=6 dB on the linearised truth model, "
              f"chattering<=0.05 V/sample, no limit cycle, detuned- and drawn-plant checks")
    description = ("tuned gains: one method, same effort and constraints for every controller "
                   "(docs/tuning.md)")
    if violated:
        method += f"; {NOT_MET}{violation_text(violated)}"
        description = (f"tuned gains that do NOT meet their constraints ({', '.join(violated)}; "
                       f"written with --allow-violations; docs/tuning.md)")
    return write_gain_file(path, values, header_lines(budget, seed, ver, command, tuned),
                           tuned={c: file_keys(c) for c in tuned}, description=description,
                           method=method, overwrite=overwrite)


def _evaluations(budget: int) -> tuple[int, str]:
    """The cost evaluations per controller the search spends of ``budget``
    (:func:`.setup.evaluations`), and a note naming the budget if that is not all of it."""
    spent = setup.evaluations(budget)
    return spent, "" if spent == budget else (
        f" (budget {budget}, spent in whole generations of {setup.POPULATION})")


# ------------------------------------------------------------------------ verification

@dataclass
class Verification:
    controller: str
    evaluation: Evaluation
    per_point: list[PointMargins]


def verify(gains: GainSet | str = "tuned", controllers: tuple[str, ...] = CONTROLLERS,
           seed: int = DEFAULT_SEED, params: Params | None = None,
           design: Params | None = None) -> dict[str, Verification]:
    """Margins, chattering, detuned- and drawn-plant checks of a gain set's controllers (plant
    ``params``, design model ``design``: as :func:`evaluate`)."""
    gains = load_gains(gains) if isinstance(gains, str) else gains
    out = {}
    for c in controllers:
        ev = evaluate(c, None, params=params, design=design, seed=seed, base=gains, full=True)
        _, each = design_margins(c, gains.values[c], params, design)
        out[c] = Verification(c, ev, each)
    return out



def header_lines(budget: int, seed: int, verification: dict[str, Verification],
                 command: str, tuned: tuple[str, ...] = CONTROLLERS) -> list[str]:
    """The header of a tuned gain file: the method, the command, and whether the ``tuned``
    controllers meet every constraint (the others keep the paper set's gains)."""
    bad = [c for c in tuned if not verification[c].evaluation.feasible]
    kept = [c for c in verification if c not in tuned]
    if bad:
        lead = f"Constraints, NOT MET by {', '.join(bad)} (written with --allow-violations):"
    else:
        lead = "Constraints met" + (f" by the tuned {', '.join(tuned)}:" if kept else ":")
    spent, note = _evaluations(budget)
    lines = [
        "Tuned gains: every controller tuned by the same method, effort and constraints",
        "(docs/tuning.md; dtaas.tuning).",
        *([f"WARNING: the tuned {', '.join(bad)} gains do NOT meet every constraint (listed "
           f"below); dtaas export refuses them without --accept-violations."] if bad else []),
        f"Method: differential evolution (best1bin, population {setup.POPULATION}, seed "
        f"{seed}), {spent} cost",
        f"evaluations per controller{note}; cost = mean ln(MAE / 1 mm) over the tuning "
        f"scenarios {', '.join(TUNING_SCENARIOS)}",
        "(none of them a built-in scenario) and both cylinders; constraints as penalties.",
        f"Regenerate: {command}",
        f"Date: {datetime.date.today().isoformat()}",
        f"{lead} stable, PM >= {PM_MIN_DEG:g} deg and GM >= {GM_MIN_DB:g} dB on the "
        "linearised truth model (dtaas.linear:",
        "both cylinders extending and retracting, at a hold and moving; SMC, ASMC: every slope "
        "of the reaching terms",
        "over |s| from 0 to valve saturation; ASMC, ADRC, ARC: at the peak gain of the dead-zone "
        "composite too),",
        f"chattering <= {CHATTER_MAX_V:g} V/sample on every tuning scenario, detuned-plant "
        "check (bulk modulus 0.7 GPa, supply 12 MPa,",
        "dead zone +30 %, friction x2, mass x1.5): no fault, settles within 2 mm, "
        f"max error <= {DETUNED_MAX_RATIO:g} x nominal + {DETUNED_MAX_ALLOW_M * 1e3:g} mm,",
        f"drawn-plant check ({ROBUST_PLANTS} plants of each draw {', '.join(ROBUST_DRAWS)} "
        f"from the seed, {', '.join(ROBUST_SCENARIOS)};",
        f"the {TAIL_PLANTS} of {TAIL_POOL} {TAIL_DRAW} plants with the most valve flow per "
        f"newton of friction, {', '.join(TAIL_SCENARIOS)}): no fault,",
        f"no limit cycle, chattering <= {ROBUST_CHATTER_MAX_V:g} V/sample.",
    ]
    for c, v in verification.items():
        ev, m = v.evaluation, v.evaluation.margins
        margins = (f"PM {m.phase_margin_deg:.1f} deg, GM {m.gain_margin_db:.1f} dB, crossover "
                   f"{m.crossover_rad_s:.1f} rad/s" if v.per_point else
                   "margins not checked (a Python plugin cannot be linearised)")
        if c in kept:
            status = (f"not tuned (the paper set's gains), constraints "
                      f"{'met' if ev.feasible else 'not met'}")
        else:
            status = ("constraints met" if ev.feasible else
                      f"constraints NOT MET: {', '.join(ev.violations)}")
        lines.append(f"  {c}: {margins}, max chattering "
                     f"{max(max(p) for p in ev.chattering_v.values()):.4f} V, {status}")
    lines.append("Fixed (not tuned): " + "; ".join(f"{c}: {n}" for c, n in FIXED_NOTES.items()))
    return lines
