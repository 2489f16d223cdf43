"""``delta-twin compare`` and ``delta-twin diagnose``: the twin loop on the command line.

``cli.build_parser`` adds them with ``add_compare_parser(sub)`` and ``add_diagnose_parser(sub)``;
each sets ``func`` to its command, which returns the exit code (errors delta_twin raises on
purpose become ``ERROR: ...`` and exit code 1 in ``cli.main``).
"""
from __future__ import annotations

import argparse
import sys
import textwrap
from pathlib import Path

COMPARE_EPILOG = """\
outputs (each written complete or not at all):
  DIR/report.md        per channel: residual RMS, max, noise floor, windows with their motion phase
  DIR/comparison.json  the same, machine-readable
  DIR/residuals.png    residual per channel with the windows shaded

examples:
  delta-twin compare recording/ --out cmp                     a rosbag2 bag against the built-in robot
  delta-twin compare run.csv --model my_robot.yaml --out cmp  a CSV against your robot
  delta-twin compare recording/ --model my_robot.yaml --model fitted.yaml --out cmp2
                                                              ... with the overlay diagnose --apply wrote

MEASURED follows shared/measurement-format.md: a bag directory (/joint_states, /delta/ee_position,
optional /delta/ee_velocity, /delta/ee_acceleration, /delta/joint_reference) or a CSV with columns
t,q_a,q_b,q_c,dq_a,dq_b,dq_c,tau_a,tau_b,tau_c,x,y,z (empty cell: not measured). Channels that
are missing are reported as not compared.
"""

DIAGNOSE_EPILOG = """\
outputs:
  DIR/diagnosis.json          noise_floor, residual_rms_before, residual_rms_final, ranking, selected, verdict
                              (explained / nominal / unexplained), standing_out (the channels that stood out)
  DIR/diagnosis_details.json  fitted parameters of the final model, ladder, correlations, run counts
  DIR/report.md               ranking table, ladder table, method
  DIR/ladder.png              residual / noise floor per channel: ideal model, then each effect added
  DIR/residuals_final.png     the residual left by the final model

Every effect of the library is a candidate (the built-in ones, entry points in the
delta_twin.effects group, and the modules your config lists under plugins:), except those your
model already switches on. Each is fitted with the plant in the loop, ranked by BIC, and the best
are added greedily while they explain a significant part of what is left and their size
matters physically (each effect states the smallest size worth reporting). DIR is replaced
as a whole once the diagnosis is complete; a failure leaves an earlier DIR as it was.

Several measurements (or a folder holding bags and CSVs) make a fleet: one diagnosis per measurement in
DIR/<name>/ (the outputs above, and DIR/<name>/fitted.yaml where an effect was selected), DIR/fleet.csv and
DIR/fleet.parquet (robot, effect, parameter, value, uncertainty, verdict) and DIR/report.md; run on every
core, or on a cluster with --cluster tcp://HOST:PORT.

examples:
  delta-twin diagnose recording/ --out diag --apply fitted.yaml
  delta-twin diagnose robot1/ robot2/ robot3.csv --out fleet
  delta-twin diagnose last_night/ --out fleet --cluster tcp://10.0.0.5:8786
  delta-twin diagnose recording/ --model my_robot.yaml --model my_plugins.yaml --out diag
  delta-twin diagnose run.csv --effects friction,payload_mass --out diag
"""


def _wrap(text: str) -> str:
    return textwrap.fill(text, 92)


def _at_least_one(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not a whole number") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value}: must be at least 1")
    return value


def add_cluster_arguments(p: argparse.ArgumentParser) -> None:
    """--cluster and --workers: where many runs go (delta_twin.study.engines)."""
    p.add_argument("--cluster", metavar="ADDRESS", help="run on a cluster: tcp://HOST:PORT (a Dask scheduler) or "
                   "ray://HOST:PORT (a Ray cluster; needs the ray package); default: this machine, every core")
    p.add_argument("--workers", type=_at_least_one, metavar="N", help="local worker processes (default: one per "
                   "core; ignored with --cluster)")


def _common(p: argparse.ArgumentParser, many: bool = False) -> None:
    if many:
        p.add_argument("measured", metavar="MEASURED", nargs="+",
                       help="rosbag2 bag directory or .csv file (shared/measurement-format.md); several, or a folder "
                            "of them, for a fleet")
    else:
        p.add_argument("measured", metavar="MEASURED",
                       help="rosbag2 bag directory or .csv file (shared/measurement-format.md)")
    p.add_argument("--model", action="append", default=[], metavar="CONFIG",
                   help="robot config or overlay YAML; repeat to stack (built-in robot first, then each file in order)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (created if needed)")
    p.add_argument("--command-source", choices=("auto", "joint_reference", "motor_angles"), default="auto",
                   help="where the replayed command comes from: /delta/joint_reference if present (auto), "
                        "or the measured motor angles, smoothed (default: auto)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")


def add_compare_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "compare", help="where the model fails: residual per channel against a measurement",
        description=_wrap("Replay the measured command through the twin's plant (the same as the nodes run) and "
                          "compare "
                    "every measured channel with the model at its own stamps: motor angles against the command, "
                    "P's position, velocity and acceleration (norm and per axis), the driving torques. Prints the "
                    "table and writes DIR/report.md, DIR/comparison.json, DIR/residuals.png."),
        epilog=COMPARE_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    _common(p)
    p.set_defaults(func=cmd_compare)
    return p


def add_diagnose_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "diagnose", help="which effect is missing: fit every candidate effect, rank, select, verdict",
        description=_wrap("Try every candidate effect of the library on the residual of MEASURED against the model "
                    "(stacked --model files), identify each effect's parameters with the plant in the loop, rank "
                    "them by BIC, select greedily while they explain a significant part of what is left, and say "
                    "whether the residual is explained. With --apply, write a config overlay of the selected "
                    "effects and fitted parameters (your config files are never touched)."),
        epilog=DIAGNOSE_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    _common(p, many=True)
    add_cluster_arguments(p)
    p.add_argument("--apply", metavar="OVERLAY.yaml",
                   help="write the selected effects with their fitted parameters as a config overlay here "
                        "(stack it after your --model files)")
    p.add_argument("--effects", metavar="LIST", help="comma-separated candidates to try (default: the whole library)")
    p.add_argument("--max-effects", type=_at_least_one, default=3, metavar="N",
                   help="select at most N effects (default 3)")
    p.set_defaults(func=cmd_diagnose)
    return p


def cmd_compare(args) -> int:
    from delta_twin.twin.compare import run_compare

    out = Path(args.out)
    run_compare(args.measured, args.model, out, command_source=args.command_source, progress=not args.quiet,
                print_fn=print)
    return 0


class _RunBar:
    """A tqdm bar counting plant runs, its text the run under way."""

    def __init__(self, disable: bool):
        from tqdm import tqdm

        self.bar = tqdm(desc="diagnose", unit=" run", disable=disable, file=sys.stderr, leave=False,
                        bar_format="{desc}: {n_fmt} plant runs [{elapsed}] {postfix}")

    def __call__(self, label: str) -> None:
        self.bar.update(1)
        self.bar.set_postfix_str(label)

    def close(self) -> None:
        self.bar.close()


def cmd_diagnose(args) -> int:
    from delta_twin.twin.diagnose import run_diagnose

    candidates = [c.strip() for c in args.effects.split(",") if c.strip()] if args.effects else None
    from delta_twin.study.fleet import fleet_measurements

    fleet = fleet_measurements(args.measured)
    if fleet is not None:                   # several measurements, or a folder of them: one diagnosis each
        from delta_twin.study.fleet import run_fleet

        run_fleet(fleet, args.model, Path(args.out), apply=args.apply, candidates=candidates,
                  max_effects=args.max_effects, command_source=args.command_source, cluster=args.cluster,
                  workers=args.workers, progress=not args.quiet, print_fn=print)
        return 0
    args.measured = args.measured[0]
    if args.cluster:
        print(f"note: --cluster {args.cluster} is for fleets (several measurements); one measurement is diagnosed "
              "here", file=sys.stderr)
    bar = _RunBar(disable=args.quiet)
    try:
        run_diagnose(args.measured, args.model, Path(args.out), apply=args.apply, candidates=candidates,
                     max_effects=args.max_effects, command_source=args.command_source, progress=bar, print_fn=print)
    finally:
        bar.close()
    return 0
