"""Cycle budget of the exported controllers on the paper's PLC (S7-1500, CPU 1511C, 1 ms).

    python benchmarks/cycle_budget.py            # about a minute; needs dtaas[export] and gcc

Counts the operations of one update of the exported Structured Text (run by
dtaas.export.st_runner with counting on) in its worst case, prices them at the CPU 1511's
typical instruction times, and finds the largest RBF node cap at which two cylinders fit in
half of the cycle. Beside it, the measured time of one update of the exported C on this
machine. docs/deployment.md explains the pricing; the figures go to
benchmarks/cycle_budget.json.

The worst case and the pricing are the package's (dtaas.export.budget, the per-CPU figures
in dtaas/data/s7_1500.toml), the ones `dtaas export --cpu` refuses an export by: the tracking
supervision's look falls on this sample, the ASMC's network is full (``max_nodes`` nodes,
every one close enough for its exponential) and every other node merges into the winner in
the same update (the longest merge pass there is).
"""

from __future__ import annotations

import json
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from dtaas import Params
from dtaas.control.gains import load_gains
from dtaas.control.layout import KINDS
from dtaas.export import exported_law, header, write_export
from dtaas.export.budget import CPUS, PRICE, priced, worst_update
from dtaas.export.st import structured_text
from dtaas.export.st_runner import StProgram
from dtaas.export.verify import C_FLAGS, StStepper, record

CYCLE_S = 1e-3
CAPS = (1, 2, 3, 4, 5, 10, 15, 20, 25, 30, 40)


def observed_worst(text: str, controller: str) -> tuple[float, int]:
    """The dearest update [s on a CPU 1511] of a recorded run (step-disturbance, front
    cylinder, tuned gains) and the node count then."""
    rec = record("step-disturbance", controller, "tuned")[0]
    stepper = StStepper(text, controller, count_ops=True)
    stepper.reset()
    ops = stepper.instance.ops
    worst, nodes = 0.0, 0
    for x in rec.inputs:
        before = dict(ops)
        _, _, n = stepper.step(x)
        t = priced({k: v - before.get(k, 0) for k, v in ops.items()})
        if t > worst:
            worst, nodes = t, n
    return worst, nodes


def measured_c(controller: str, folder: Path) -> float:
    """Mean time [s] of one update of the exported C on this machine, over a recorded run
    (step-disturbance, front cylinder, tuned gains), compiled with -O2."""
    write_export("c", controller, "tuned", out=folder, verify=False)
    rec = record("step-disturbance", controller, "tuned")[0]
    rec.inputs.astype("<f8").tofile(folder / "inputs.bin")
    px = f"dtaas_{controller}"
    (folder / "bench.c").write_text(f"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <time.h>
#include "{px}.h"
int main(void) {{
    static double x[20000][5]; size_t n = fread(x, sizeof x[0], 20000, fopen("inputs.bin", "rb"));
    {px}_state st; struct timespec a, b; double sum = 0.0; int rep; size_t k;
    clock_gettime(CLOCK_MONOTONIC, &a);
    for (rep = 0; rep < 20; rep++) {{
        {px}_reset(&st);
        for (k = 0; k < n; k++) {{
            {px}_measurement m = {{x[k][0], x[k][1], x[k][2]}};
            {px}_reference r = {{x[k][3], x[k][4]}};
            sum += {px}_step(&st, &{px}_defaults, m, r);
        }}
    }}
    clock_gettime(CLOCK_MONOTONIC, &b);
    printf("%.6e %g\\n", ((b.tv_sec - a.tv_sec) + 1e-9 * (b.tv_nsec - a.tv_nsec)) / (20.0 * n), sum);
    return 0;
}}
""")
    subprocess.run(["gcc", *C_FLAGS, "-o", "bench", "bench.c", f"{px}.c", "-lm"], cwd=folder,
                   check=True)
    out = subprocess.run(["./bench"], cwd=folder, capture_output=True, text=True, check=True)
    return float(out.stdout.split()[0])


def main() -> None:
    params = Params()
    results = {"cycle_s": CYCLE_S, "cpu": "S7-1500 CPU 1511 (typical instruction times)",
               "price": {k: list(v) for k, v in PRICE.items()}, "controllers": {}}
    print(f"{'controller':10} {'nodes':>5} {'float':>6} {'int':>5} {'EXP':>4} {'calls':>5} "
          f"{'1 cyl [us]':>10} {'2 cyl [% of 1 ms]':>17}")
    with tempfile.TemporaryDirectory() as tmp:
        for controller in KINDS:
            law = exported_law(controller, load_gains("tuned"))
            text = structured_text(law, header(law, "plc", "nominal"))
            program = StProgram.parse(text)
            rows = []
            for cap in (CAPS if controller == "asmc" else (0,)):
                ops = worst_update(program, controller, cap, params)
                t = priced(ops)
                rows.append({"nodes": cap, "ops": ops, "one_cylinder_s": t,
                             "two_cylinders_share": 2 * t / CYCLE_S,
                             "two_cylinders_share_by_cpu": {
                                 cpu: 2 * priced(ops, cpu) / CYCLE_S for cpu in CPUS}})
                print(f"{controller:10} {cap:5d} {ops.get('float', 0):6d} {ops.get('int', 0):5d} "
                      f"{ops.get('EXP', 0):4d} {ops.get('call', 0):5d} {t * 1e6:10.1f} "
                      f"{200 * t / CYCLE_S:16.1f}%")
            folder = Path(tmp, controller)
            folder.mkdir()
            c_time = measured_c(controller, folder)
            fits = {cpu: max([r["nodes"] for r in rows
                              if r["two_cylinders_share_by_cpu"][cpu] <= 0.5], default=None)
                    for cpu in CPUS}
            seen, seen_nodes = observed_worst(text, controller)
            results["controllers"][controller] = {
                "worst_case": rows, "largest_node_cap_that_fits": fits,
                "observed_worst_update_s": seen, "observed_worst_nodes": seen_nodes,
                "measured_c_update_s_this_machine": c_time}
            print(f"{controller:10} dearest update of step-disturbance (tuned): "
                  f"{seen * 1e6:.1f} us on a 1511 ({seen_nodes} nodes); node cap that fits "
                  f"two cylinders in half the cycle, by CPU: {fits}")
            print(f"{controller:10} measured C update on this machine: {c_time * 1e9:.0f} ns")
    path = Path(__file__).with_name("cycle_budget.json")
    path.write_text(json.dumps(results, indent=1) + "\n")
    print(f"wrote {path.name}")


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
