"""Speed of the compiled closed loop, measured side by side with its alternatives.

    python benchmarks/run.py                       # about 5 minutes on 2 quiet cores
    python benchmarks/run.py --quick               # a smoke run of the script (shorter runs)
    python benchmarks/run.py --only batch tune     # some pieces; the file keeps the others

Prints a table and writes benchmarks/results.json (docs/performance.md explains every
figure). Each piece of ``benchmarks/measure/`` measures one thing and returns its figures;
this driver runs them in order, merges their figures and checks the targets. All runs are
the 25 s ``target`` scenario with ASMC on both cylinders and the full truth model unless
stated. The machine may be shared: every figure is a median where repeated, wall and CPU
time are both recorded, and the ratios come from runs made one after the other.
"""

from __future__ import annotations

import argparse
import datetime
import importlib
import json
import os
import sys
from pathlib import Path

import numpy as np

import dtaas
from measure.common import CONTROLLER, SCENARIO, Settings
from measure.machine import machine
from measure.summary import check, table

HERE = Path(__file__).resolve().parent
# piece -> its module, imported when it runs: the batch's workers re-run this file as their
# main module, and should not import every piece (scipy, the identification) each time
PIECES = {"single_run": "single_run", "pure_python": "pure_python", "solve_ivp": "solve_ivp",
          "batch": "batch", "controller_update": "controller_update", "profile": "loop_profile",
          "start": "start", "robustness": "robustness", "tune": "tune", "identify": "identify",
          "plugins": "plugins"}


def merge(parts: list[dict]) -> dict:
    """The pieces' ``results`` and ``details`` in one; a figure that is a dict (one entry per
    piece, ``controller_update_us``) is merged entry by entry; later parts win."""
    out = {"results": {}, "details": {}}
    for part in parts:
        for section in out:
            for key, value in part[section].items():
                if section == "results" and isinstance(value, dict):
                    out[section].setdefault(key, {}).update(value)
                else:
                    out[section][key] = value
    return out


def _command(args) -> str:
    words = ["python benchmarks/run.py", "--quick" if args.quick else "",
             f"--jobs {args.jobs}" if args.jobs else "",
             " ".join(["--only", *args.only]) if args.only else "",
             " ".join(["--skip", *args.skip]) if args.skip else ""]
    return " ".join(w for w in words if w)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="short runs, to test the script")
    ap.add_argument("--out", type=Path, default=HERE / "results.json")
    ap.add_argument("--jobs", type=int, default=None, help="batch size (default 160)")
    ap.add_argument("--only", nargs="+", choices=PIECES, default=None, metavar="PIECE",
                    help=f"measure only these pieces ({', '.join(PIECES)}); the figures of "
                         f"the others stay as they are in --out")
    ap.add_argument("--skip", nargs="+", choices=PIECES, default=(), metavar="PIECE",
                    help="measure every piece but these; their figures stay as in --out")
    args = ap.parse_args(argv)
    names = [n for n in (args.only or PIECES) if n not in args.skip]
    settings = Settings(quick=args.quick, jobs=args.jobs)
    params = settings.params
    info = machine()
    print(f"dtaas {dtaas.__version__}, {info['cpu_model']}, {info['nproc']} CPUs, "
          f"load {info['load_average_start'][0]:.2f}; {params.simulation.integrator} "
          f"rtol {params.simulation.rtol:g}", flush=True)
    partial = len(names) < len(PIECES)
    earlier = (json.loads(args.out.read_text()) if partial and args.out.exists()
               else {"results": {}, "details": {}, "pieces": {}})
    command = _command(args)
    parts, measured_by = [earlier], {}
    for name in names:
        print(f"{name} ...", flush=True)
        measured_by[name] = {"command": command, "git_commit": info["git_commit"],
                             "git_dirty": info["git_dirty"],
                             "date": datetime.datetime.now().isoformat(timespec="seconds"),
                             "load_average_start": list(os.getloadavg())}
        parts.append(importlib.import_module(f"measure.{PIECES[name]}").measure(settings))
        measured_by[name]["load_average_end"] = list(os.getloadavg())
    merged = merge(parts)
    info["load_average_end"] = list(os.getloadavg())
    header = {"scenario": SCENARIO, "controller": CONTROLLER,
              "quick": args.quick or bool(earlier["results"].get("quick")),
              "integrator": params.simulation.integrator, "rtol": params.simulation.rtol}
    results = {**header, **{k: v for k, v in merged["results"].items() if k not in header}}
    doc = {"results": results, "targets": check(results),
           "machine": earlier.get("machine", info), "details": merged["details"],
           "command": earlier.get("command", command),
           "pieces": {**earlier.get("pieces", {}), **measured_by}}
    print()
    print(table(results))
    p = merged["details"].get("profile")
    if p:
        print(f"\nprofile (CPU): plant {p['fraction_plant']:.0%}, controllers "
              f"{p['fraction_controller']:.0%}, sensors and loop "
              f"{p['fraction_sensors_and_loop']:.0%} of the compiled loop; {p['rhs_ns']:.0f} ns "
              f"per rhs, {p['controller_update_ns']:.0f} ns per controller update; Python "
              f"around the kernel {p['python_overhead_s'] * 1e3:.1f} ms per run")
    args.out.write_text(json.dumps(doc, indent=1, default=_json_default) + "\n")
    print(f"wrote {args.out}")
    return 0


def _json_default(v):
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    if isinstance(v, np.bool_):
        return bool(v)
    raise TypeError(type(v))


if __name__ == "__main__":
    sys.exit(main())
