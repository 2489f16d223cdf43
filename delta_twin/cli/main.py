"""``delta-twin``: the command line of the twin (also ``python -m delta_twin``).

Errors that delta_twin raises on purpose (bad config, bad measurement, a diverging run) are
printed as ``ERROR: ...`` with exit code 1; anything else is a bug and shows its traceback.
"""
from __future__ import annotations

import argparse
import signal
import sys
import threading
from pathlib import Path

from delta_twin.core.errors import DeltaTwinError

EPILOG = """\
examples:
  delta-twin run reference --out results/ref      the paper's ideal model, bag + summary + plot
  delta-twin run S3 --out results/s3              one scenario of the study (reference, S1..S7)
  delta-twin run my_scenario.yaml --out out/      any scenario file (an overlay of config/robot.yaml)
  delta-twin study --out results                  reference and S1-S7, deviations, additivity, report.md
  delta-twin compare robot_bag/ --out cmp/        where the model fails, per channel and phase of the motion
  delta-twin diagnose robot_bag/ --out diag/ --apply fitted.yaml
                                                  which effect is missing, its parameters, an overlay to add it
  delta-twin diagnose recordings/ --out fleet/    every robot's recording in a folder: fleet.csv, report.md
  delta-twin sweep config/sweeps/tolerances.yaml --out sweep/
                                                  many runs, parameters drawn from a SPEC: table, report.md
  delta-twin sweep SPEC.yaml --out sweep/ --cluster tcp://HOST:8786   ... on a Dask cluster

Config files stack: the built-in robot (config/robot.yaml) and effect defaults
(config/effects.yaml) first, then every --model file in order, then the scenario.
DDS stays on the loopback interface unless DELTA_TWIN_DDS_LAN=1.
"""


def cmd_run(args) -> int:
    from delta_twin.study.scenarios import run_scenario

    out = Path(args.out)
    summary = run_scenario(args.scenario, args.model, out, progress=not args.quiet, print_fn=print)
    print(f"\nwrote {out / 'summary.json'}, {out / 'bags' / summary['scenario']}, {summary['plot']}")
    return 0


def cmd_study(args) -> int:
    from delta_twin.study.reproduce import run_study

    run_study(Path(args.out), args.model, progress=not args.quiet, print_fn=print,
              scenarios=args.scenarios.split(",") if args.scenarios else None, jobs=args.jobs)
    return 0


def cmd_sweep(args) -> int:
    from delta_twin.study.sweep import run_sweep

    run_sweep(args.spec, Path(args.out), cluster=args.cluster, workers=args.workers, progress=not args.quiet,
              print_fn=print)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="delta-twin", description="Digital twin of a Delta parallel robot: simulate the paper's study, "
        "compare with measurements, diagnose what the model lacks.",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    def common(p):
        p.add_argument("--model", action="append", default=[], metavar="CONFIG",
                       help="robot config or overlay YAML; repeat to stack (base first, overlays after)")
        p.add_argument("--out", required=True, metavar="DIR", help="output folder (created; earlier results are "
                       "replaced only by complete new ones)")
        p.add_argument("--quiet", action="store_true", help="no progress bars")

    p_run = sub.add_parser("run", help="simulate one scenario: bag, summary.json, plot",
                           description="Simulate one scenario through the plant and write DIR/bags/<name>/ "
                           "(rosbag2, MCAP), DIR/summary.json and DIR/<name>.png.")
    p_run.add_argument("scenario", help="reference, S1..S7 (built in) or a scenario YAML file")
    common(p_run)
    p_run.set_defaults(func=cmd_run)

    p_study = sub.add_parser("study", help="the paper's study: reference and S1-S7, report.md",
                             description="Run the reference and S1-S7 (and the preloaded clearance variants), "
                             "record each as a bag under DIR/bags/, compute the deviations e_X = X_p - X and the "
                             "additive predictions, and write DIR/report.md, plots and DIR/summary.json.")
    common(p_study)
    p_study.add_argument("--scenarios", metavar="LIST", help="comma-separated subset, e.g. S1,S2,S4 (default: all)")
    p_study.add_argument("--jobs", type=int, default=None, metavar="N",
                         help="scenarios run in N worker processes (default: 2 or the number of CPUs if fewer)")
    p_study.set_defaults(func=cmd_study)
    from delta_twin.cli.twin import add_cluster_arguments, add_compare_parser, add_diagnose_parser

    p_sweep = sub.add_parser(
        "sweep", help="many runs with parameters drawn from a SPEC: table, histograms, sensitivity, report.md",
        description="Run the SPEC's base model once per sample of its parameters (distributions or a Latin "
        "hypercube / Sobol design), locally on every core or on a cluster; store each run as it finishes "
        "(DIR/runs/), then write DIR/sweep.parquet, DIR/sweep.csv and DIR/report.md. Run again on the same DIR "
        "to finish an interrupted sweep: only the missing runs run. SPEC format: config/sweeps/tolerances.yaml.")
    p_sweep.add_argument("spec", metavar="SPEC.yaml", help="the sweep: base model, parameters, design, n, seed, "
                         "outputs")
    p_sweep.add_argument("--out", required=True, metavar="DIR", help="output folder (new, or this sweep's earlier "
                         "folder to finish it)")
    add_cluster_arguments(p_sweep)
    p_sweep.add_argument("--quiet", action="store_true", help="no progress bar")
    p_sweep.set_defaults(func=cmd_sweep)

    add_compare_parser(sub)
    add_diagnose_parser(sub)
    return parser


class Terminated(BaseException):
    """SIGTERM, raised like Ctrl-C so that every output under way is cleaned up on the way out."""


def _on_sigterm(signum, frame):  # noqa: ARG001
    raise Terminated()


def main(argv=None) -> int:
    from delta_twin.io.files import check_output_file, check_output_folder

    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    previous = signal.signal(signal.SIGTERM, _on_sigterm) if threading.current_thread() is threading.main_thread() \
        else None
    try:
        # an output location that cannot be written is refused before the work starts
        if getattr(args, "out", None):
            check_output_folder(args.out)
        if getattr(args, "apply", None):
            check_output_file(args.apply, "--apply")
        return args.func(args)
    except DeltaTwinError as exc:
        print(f"ERROR: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("ERROR: interrupted; every output is either its earlier complete result or the new complete one",
              file=sys.stderr)
        return 130
    except Terminated:
        print("ERROR: terminated (SIGTERM); every output is either its earlier complete result or the new complete "
              "one", file=sys.stderr)
        return 143
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
