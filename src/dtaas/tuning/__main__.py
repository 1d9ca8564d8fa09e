"""``python -m dtaas.tuning``: the ablation and the tables of docs/tuning.md."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


from .setup import CONTROLLERS, DEFAULT_BUDGET, DEFAULT_SEED, VARIANTS
from .search import tune
from .files import verify
from .report import report_markdown, verification_markdown


def _main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m dtaas.tuning", description=__doc__.split("\n")[0])
    ap.add_argument("--budget", type=int, default=DEFAULT_BUDGET)
    ap.add_argument("--seed", type=int, default=DEFAULT_SEED)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--verify", metavar="GAINS", help="check a gain set's constraints")
    ap.add_argument("--ablation", metavar="JSON", help="tune the ablation variants by the same "
                    "method and write their gains to JSON")
    ap.add_argument("--report", action="store_true", help="print the comparison tables of "
                    "docs/tuning.md (markdown)")
    ap.add_argument("--ablation-gains", metavar="JSON", help="variant gains for --report")
    ap.add_argument("--verify-report", metavar="GAINS", help="print the margin, chattering and "
                    "detuned-plant tables of a gain set (markdown)")
    a = ap.parse_args(argv)
    say = lambda s: print(s, file=sys.stderr, flush=True)   # noqa: E731
    if a.verify:
        for c, v in verify(a.verify, seed=a.seed).items():
            ev = v.evaluation
            print(f"{c}: feasible {ev.feasible}, PM {ev.margins.phase_margin_deg:.1f} deg, "
                  f"GM {ev.margins.gain_margin_db:.1f} dB, cost {ev.cost:.4f}, "
                  f"geomean MAE {ev.geometric_mean_mae_mm:.4f} mm, violations {ev.violations}")
    if a.verify_report:
        print(verification_markdown(a.verify_report, a.seed))
    if a.ablation:
        import json
        out = {}
        for name in VARIANTS:
            if name in CONTROLLERS:
                continue
            out[name] = tune(name, a.budget, a.seed, say, a.workers)
            Path(a.ablation).write_text(json.dumps(out, indent=1), encoding="utf-8")
        say(f"wrote {a.ablation}")
    if a.report:
        import json
        variants = (json.loads(Path(a.ablation_gains).read_text(encoding="utf-8"))
                    if a.ablation_gains else {})
        print(report_markdown(variants))
    return 0



if __name__ == "__main__":
    sys.exit(_main())
