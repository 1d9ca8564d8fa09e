"""Tuning of the controllers' gains: one method, the same effort, the same constraints.

The method (docs/tuning.md):

* **Search.** Differential evolution (``scipy.optimize.differential_evolution``, strategy
  ``best1bin``, deferred updating, no gradient polish) over each controller's free gains, in
  log space for every positive gain. Every controller gets the same budget of cost
  evaluations, the same population size and the same seed; the initial population is a
  Latin hypercube of the same size plus the paper's point (clipped to the bounds).
* **Objective.** The tuning scenarios of :data:`TUNING_SCENARIOS` (written for tuning, none of
  them a built-in scenario): a mixed-direction step, a sine at 0.25 Hz, smooth moves at
  0.15 m/s and a hold under four disturbances. The cost is the mean over scenarios and
  cylinders of ``ln(MAE / 1 mm)``: the log of the geometric-mean absolute error, so that every
  scenario counts by its relative improvement and no normalisation constant has to be chosen.
* **Constraints** (as penalties; all of them checked again on the rounded gains that ship):
  the loops on the linearised truth model (:func:`design_margins`, :mod:`dtaas.linear`:
  both chambers, the platform and its load resonance, the spools, the computation delay, the
  other cylinder's loop closed) are stable with phase margin >= 45 deg and gain margin
  >= 6 dB at every operating point (both cylinders, extending and retracting, at a hold and
  moving), for the SMC and ASMC at every slope of the reaching terms over ``|s|`` from 0 to
  valve saturation, and for the ASMC with its dead-zone inverse at the peak of the
  composite's gain as well. Chattering ``mean |u[k] - u[k-1]|`` <= 0.05 V per sample on
  every tuning scenario with sensor noise. The detuned-plant check (in :func:`evaluate`,
  plant :func:`detuned_params`): the same gains, designed for the nominal plant, on a plant
  with a softer oil, a lower supply, a wider dead zone, twice the friction and 1.5 times the
  mass must stay fault-free, settle, keep its error bounded, respect the chattering limit
  and show no sustained limit cycle. The drawn-plant check (:func:`robust_params`): on 12
  plants of each robustness draw around the tuned-for plant (the model's ranges, heavier and
  softer plants), drawn from the tuning seed, the sine of ``tune-sine`` must run fault-free,
  with no limit cycle and chattering <= 0.1 V per sample; so must ``tune-sine`` and
  ``tune-disturbance`` on the draw's tail (:func:`tail_params`: the 8 of 100 heavy-soft
  plants with the most valve flow per newton of Coulomb friction).

``dtaas tune --out PATH`` tunes and writes a gain file (:func:`tune_all`,
:func:`write_tuned_set`: only if every tuned controller meets every constraint, unless asked
to write it marked as not meeting them, :data:`NOT_MET`); ``python -m dtaas.tuning
--ablation JSON`` tunes the ablation variants, ``--verify-report GAINS`` and ``--report``
print the tables of docs/tuning.md.

Modules, each with one concern: :mod:`.setup` (limits, budget, search space, variants),
:mod:`.scenarios` (tuning scenarios, detuned and drawn plants), :mod:`.objective` (margins,
runs, cost and constraints of a candidate), :mod:`.search` (differential evolution), :mod:`.files`
(verification and gain files), :mod:`.report` (the tables of docs/tuning.md) and
``__main__`` (``python -m dtaas.tuning``). This package re-exports their public names.
"""


from __future__ import annotations

from .setup import (CHATTER_MAX_V, CONTROLLERS, DEFAULT_BUDGET, DEFAULT_SEED, DETUNED_FACTORS,
                    DETUNED_MAX_ALLOW_M, DETUNED_MAX_RATIO, FIXED, FIXED_NOTES, GM_MIN_DB,
                    INFEASIBLE_BASE, PENALTY_WEIGHT, PM_MIN_DEG, POPULATION, ROBUST_CHATTER_MAX_V,
                    ROBUST_DRAWS, ROBUST_PLANTS, ROBUST_SCENARIOS, SEARCH_SPACE, SETTLE_BAND_M,
                    SURFACE_POINTS, TAIL_DRAW, TAIL_PLANTS, TAIL_POOL, TAIL_SCENARIOS, TIED,
                    VARIANTS, evaluations, generations)
from .scenarios import (ENDS_IN_HOLD, TUNING_SCENARIOS, detuned_params, flow_per_friction,
                        robust_params, tail_params, tuning_scenarios)
from .objective import (Evaluation, PointMargins, RunSummary, design_margins, evaluate, file_keys,
                        free_values, gain_values, paper_set, run_summary)
from .search import (initial_population, round_gains, tune, tune_all)
from .files import (NOT_MET, ConstraintsNotMet, Verification, constraints_not_met,
                    gain_file_text, header_lines, verify, violation_text, write_gain_file,
                    write_tuned_set)
from .report import (RANKED_SCENARIOS, ablation_entries, comparison, markdown_table, ranking,
                     report_markdown, scenario_metrics, seed_robustness, variant_gains,
                     verification_markdown)

__all__ = [
    "CHATTER_MAX_V", "CONTROLLERS", "DEFAULT_BUDGET", "DEFAULT_SEED", "DETUNED_FACTORS",
    "DETUNED_MAX_ALLOW_M", "DETUNED_MAX_RATIO", "FIXED", "FIXED_NOTES", "GM_MIN_DB",
    "INFEASIBLE_BASE", "PENALTY_WEIGHT", "PM_MIN_DEG", "POPULATION", "ROBUST_CHATTER_MAX_V",
    "ROBUST_DRAWS", "ROBUST_PLANTS", "ROBUST_SCENARIOS", "SEARCH_SPACE",
    "SETTLE_BAND_M", "SURFACE_POINTS", "TAIL_DRAW", "TAIL_PLANTS", "TAIL_POOL", "TAIL_SCENARIOS",
    "TIED", "VARIANTS", "evaluations", "generations", "ENDS_IN_HOLD", "TUNING_SCENARIOS",
    "detuned_params", "flow_per_friction", "robust_params", "tail_params", "tuning_scenarios",
    "Evaluation", "PointMargins", "RunSummary",
    "design_margins", "evaluate", "file_keys", "free_values", "gain_values", "paper_set",
    "run_summary", "initial_population", "round_gains", "tune", "tune_all", "NOT_MET",
    "ConstraintsNotMet", "Verification", "constraints_not_met", "gain_file_text",
    "header_lines", "verify", "violation_text", "write_gain_file", "write_tuned_set",
    "RANKED_SCENARIOS", "ablation_entries", "comparison", "markdown_table", "ranking",
    "report_markdown", "scenario_metrics", "seed_robustness", "variant_gains",
    "verification_markdown"]
