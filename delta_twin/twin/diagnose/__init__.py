"""Which effect is the model missing? (``delta-twin diagnose``)

Every candidate effect of the library (``effects.available_effects()``: the built-in ones, entry
points and the user's ``plugins``), except those the model already has, is tried on the
residual of the measurement against the nominal model: its parameters are identified with the
plant in the loop, it gets an uncertainty, a residual after and a criterion; the best are added
greedily while they explain a significant part of what is left.

What is fitted is what the effect class declares, built-in and user's alike: its ``fit_*``
attributes (``fit_parameters``, ``fit_start``, ``fit_null``, ``fit_simulation``, ``fit_chaotic``;
``delta_twin.effects.FitSpec`` reads them); without them every numeric parameter is fitted from
its config default. The built-in effects say on their classes what they fit and why.

The package, one module per job:

* ``objective``: the noise-weighted residual vector, its low-pass at LOWPASS_HZ, the criterion
  BIC = N ln(RSS_w / N) + k ln N;
* ``runner``: the plant runs, cached, counted and timed (identification runs use the effect's
  ``fit_simulation``, e.g. looser tolerances, and output only at the measured stamps);
* ``fit``: one candidate's (or a group's) parameters: linearisation, verification run,
  least-squares refinement with a Broyden-updated Jacobian, the uncertainty;
* ``search``: the linearised ranking, the refinement of the best, the greedy selection;
* ``verdict``: the stop rule, the verdict, what an unexplained residual correlates with;
* ``diagnosis``: ``diagnose`` (the steps put together) and its result ``Diagnosis``;
* ``report``: the --apply overlay, the ladder plot, report.md, the JSON files, the console summary;
* ``run``: ``run_diagnose``, what the command does from files to files.

Each module's docstring gives its part of the method.
"""
from delta_twin.effects import FitSpec
from delta_twin.twin.diagnose.diagnosis import Diagnosis, diagnose
from delta_twin.twin.diagnose.fit import EXPENSIVE_REFINE_RUNS, EXPENSIVE_RUN_EVALUATIONS, EXPENSIVE_RUN_S, Candidate
from delta_twin.twin.diagnose.objective import FIT_CHANNELS, LOWPASS_HZ, Objective
from delta_twin.twin.diagnose.report import (format_summary, overlay_document, plot_ladder, report_markdown,
                                             write_outputs, write_overlay)
from delta_twin.twin.diagnose.run import run_diagnose
from delta_twin.twin.diagnose.search import VERIFY_MARGIN
from delta_twin.twin.diagnose.verdict import (EXPLAINED_FALL, EXPLAINED_RATIO, LEVEL_FACTOR, MIN_BIC_DROP,
                                              MIN_EXCESS_FRACTION, NOISE_STOP)

__all__ = ["Candidate", "Diagnosis", "EXPENSIVE_REFINE_RUNS", "EXPENSIVE_RUN_EVALUATIONS", "EXPENSIVE_RUN_S", "EXPLAINED_FALL", "EXPLAINED_RATIO",
           "FIT_CHANNELS", "FitSpec", "LEVEL_FACTOR", "LOWPASS_HZ", "MIN_BIC_DROP", "MIN_EXCESS_FRACTION",
           "NOISE_STOP", "Objective", "VERIFY_MARGIN", "diagnose", "format_summary", "overlay_document",
           "plot_ladder", "report_markdown", "run_diagnose", "write_outputs", "write_overlay"]
