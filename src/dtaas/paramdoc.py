"""Render docs/parameters.md from the parameter metadata: ``python -m dtaas.paramdoc``.

A test checks that the shipped page equals this rendering, so the page cannot go stale.
"""

from __future__ import annotations

import dataclasses

from .control.gains import SCHEMA
from .params import _describe_range, group_classes
from .plant.layout import DISTURBANCE_CHANNELS


GROUP_DOCS = {
    "fluid": "Hydraulic oil and its compressibility (chamber continuity, cavitation floor).",
    "supply": "Constant-pressure supply, tank and the port relief valves (paper Fig. 2 item 10).",
    "cylinder": "Each lifting cylinder (single rod, asymmetric; both cylinders alike).",
    "valve": "Each 4/3 closed-centre proportional valve: orifices, dead zone, saturation, spool.",
    "friction": "Stribeck + Coulomb + viscous friction of each cylinder (Simscape form).",
    "end_stop": "Stiff spring-damper contact beyond the stroke.",
    "platform": "The rigid platform carried by both rods (paper eq. 1, docs/model.md sec. 6).",
    "sensors": "Position and pressure sensors (noise, quantisation, computation delay).",
    "simulation": "Sampling and integration.",
}


def _default(f) -> str:
    v = f.default
    if isinstance(v, bool):
        return "true" if v else "false"
    return f"{v:.6g}" if isinstance(v, float) else str(v)


def render() -> str:
    lines = ["# Parameters", "",
             "Every plant parameter, as written in a `--params` TOML file: one table per group,",
             "`key = value` in SI units. Unknown tables or keys, wrong types, NaN/inf and values",
             "outside the allowed range are rejected with a one-line error (exit code 2).",
             "The source column says where each value comes from; docs/model.md sec. 11 gives",
             "the reasoning, and docs/model.md secs. 3-8 the equations each parameter enters.",
             "Generated from the code by `python -m dtaas.paramdoc > docs/parameters.md`.", "",
             "```toml", "# example: a stiffer oil and a narrower dead zone", "[fluid]",
             "bulk_modulus = 1.4e9", "", "[valve]", "deadzone_lower = -1.0",
             "deadzone_upper = 0.8", "```", ""]
    for table, cls in group_classes().items():
        lines += [f"## [{table}]", "", GROUP_DOCS[table], "",
                  "| name | unit | meaning | default | allowed | source |",
                  "|---|---|---|---|---|---|"]
        for f in dataclasses.fields(cls):
            m = f.metadata
            lines.append(f"| `{f.name}` | {m['unit']} | {m['doc']} | {_default(f)} | "
                         f"{_describe_range(m)} | {m['source']} |")
        lines.append("")
    lines += ["## Derived quantities", "",
              "- areas `A1 = pi/4 bore^2`, `A2 = pi/4 (bore^2 - rod^2)`, ratio `n = A2/A1`;",
              "- dead-zone slopes `k_vs = 1/(command_limit - deadzone_upper)`, "
              "`k_vr = 1/(command_limit + deadzone_lower)` [1/V]: full opening at the limit;",
              "- orifice gain `Cd * port_area * sqrt(2/density)`;",
              "- platform mass matrix and static rod loads from `mass`, `pitch_inertia`, "
              "`cg_offset`, `spacing` and `piston_mass` (docs/model.md sec. 6).", "",
              "## Disturbance channels (scenario files)", "",
              "| channel | unit | meaning |", "|---|---|---|"]
    for name, (_, unit, doc) in DISTURBANCE_CHANNELS.items():
        lines.append(f"| `{name}` | {unit} | {doc} |")
    lines += ["", "## Controller gains (`--gains` files)", "",
              "Gain files are written in mm and V, the units the paper's gains are read in "
              "(docs/paper-deviations.md); the code converts them to SI.", ""]
    for section, gains in SCHEMA.items():
        lines += [f"### [{section}]", "", "| key | unit | meaning |", "|---|---|---|"]
        lines += [f"| `{k}` | {g.unit} | {g.doc} |" for k, g in gains.items()]
        lines.append("")
    return "\n".join(lines)


RANGES_MARK = "<!-- ranges: filled from dtaas.batch -->"


def ranges_table() -> str:
    """The Monte Carlo draws of :mod:`dtaas.batch` as the Markdown table of docs/model.md
    sec. 13 (the lines after :data:`RANGES_MARK`): ``python -m dtaas.paramdoc --ranges``."""
    from .batch import perturbation_table     # late: it imports the simulator

    lines = ["| parameter | drawn as | around the nominal plant | unit |", "|---|---|---|---|"]
    for r in perturbation_table():
        if r["kind"] == "scale":
            drawn = f"base x {r['low']:.4g} to {r['high']:.4g}"
        else:
            drawn = f"base {r['low']:+.4g} to {r['high']:+.4g} {r['unit']}"
        lines.append(f"| `{r['parameter']}` | {drawn} | {r['from']:.4g} to {r['to']:.4g} | "
                     f"{r['unit']} |")
    return "\n".join(lines)


if __name__ == "__main__":
    import sys

    print(ranges_table() if sys.argv[1:] == ["--ranges"] else render())
