#!/usr/bin/env python3
"""The ballbot front door: run a scenario, record and replay bags, make reports, run the demo.

    python orchestrate.py run SCENARIO.yaml [--bag DIR] [--out DIR] [--realtime] [--no-cbf]
                          [--no-disturbance-compensation] [--params FILE] [--domain-id N]
                          [--duration S]
    python orchestrate.py report BAG [--scenario YAML] --out DIR
    python orchestrate.py demo [--out DIR]
    python orchestrate.py record | play | info ...   (bags; see ballbot_msgs_py.bag_cli)

Every subcommand has ``--help``. Bad input gives one line on stderr and a non-zero exit.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

BAG_COMMANDS = ("record", "play", "info")


def _run(args: argparse.Namespace) -> int:
    from ballbot_msgs_py.run_command import RunOptions, run
    return run(RunOptions(
        scenario_path=args.scenario, bag=args.bag, out=args.out, realtime=args.realtime,
        no_cbf=args.no_cbf, no_disturbance_compensation=args.no_disturbance_compensation,
        params=args.params, domain_id=args.domain_id, duration=args.duration,
        discovery_range=args.discovery_range, quiet=args.quiet))


def _report(args: argparse.Namespace) -> int:
    from ballbot_msgs_py.report import main_report
    return main_report(args.bag, args.scenario, args.out)


def _demo(args: argparse.Namespace) -> int:
    from ballbot_msgs_py.demo import main_demo
    return main_demo(args.out, domain_id=args.domain_id)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="orchestrate.py", description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    run = sub.add_parser("run", help="run one scenario (nodes as separate processes)",
                         description="Start the simulator, ESO, NMPC and obstacle nodes as "
                         "separate processes, publish the scenario's reference on ballbot/plan, "
                         "stop at the end of the scenario and summarize. Exit 0 when every "
                         "node stayed healthy (a collision is reported in the summary, not in "
                         "the exit code); 1 when a node died; 2 on bad input; 130 interrupted.")
    run.add_argument("scenario", metavar="SCENARIO.yaml", help="config/scenarios/*.yaml")
    run.add_argument("--bag", metavar="DIR", help="record every topic to a rosbag2 MCAP bag")
    run.add_argument("--out", metavar="DIR", help="write DIR/summary.json (and DIR/logs/)")
    run.add_argument("--realtime", action="store_true",
                     help="pace the simulator to the wall clock (default: lockstep)")
    run.add_argument("--no-cbf", action="store_true", help="ablation: controller without CBF")
    run.add_argument("--no-disturbance-compensation", action="store_true",
                     help="ablation: controller ignores the ESO's disturbance estimate")
    run.add_argument("--params", metavar="FILE",
                     help="parameter overrides in 'node_name: ros__parameters:' form")
    run.add_argument("--domain-id", type=int, metavar="N",
                     help="ROS_DOMAIN_ID of the run (default: the environment's)")
    run.add_argument("--duration", type=float, metavar="S",
                     help="sim time to run [s] (default: the scenario's duration)")
    run.add_argument("--discovery-range", default="LOCALHOST",
                     choices=("LOCALHOST", "SUBNET", "SYSTEM_DEFAULT", "OFF"),
                     help="ROS_AUTOMATIC_DISCOVERY_RANGE of the run (default LOCALHOST)")
    run.add_argument("--quiet", action="store_true", help="no progress and no summary table")
    run.set_defaults(func=_run)

    report = sub.add_parser("report", help="figures and metrics from a bag",
                            description="Make PNG figures (trajectory, x/y vs reference, CBF "
                            "values, Euler angles true vs ESO, wheel torques, solve time) and "
                            "summary.json from a bag alone.")
    report.add_argument("bag", metavar="BAG", help="bag directory or .mcap file")
    report.add_argument("--scenario", metavar="YAML",
                        help="scenario file (default: the one recorded in the bag)")
    report.add_argument("--out", metavar="DIR", required=True, help="output directory")
    report.set_defaults(func=_report)

    demo = sub.add_parser("demo", help="reproduce the paper's section 4 (what `make demo` runs)",
                          description="Run paper_static, paper_moving and paper_static --no-cbf "
                          "with bags, make their figures and a markdown table of the summaries.")
    demo.add_argument("--out", default="out", metavar="DIR", help="output directory (out)")
    demo.add_argument("--domain-id", type=int, metavar="N", help="ROS_DOMAIN_ID of the runs")
    demo.set_defaults(func=_demo)

    for name in BAG_COMMANDS:
        p = sub.add_parser(name, help=f"bags: {name} (see `orchestrate.py {name} --help`)",
                           add_help=False)
        p.add_argument("rest", nargs=argparse.REMAINDER)
        p.set_defaults(func=None)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in BAG_COMMANDS:
        from ballbot_msgs_py.bag_cli import main as bag_main
        return bag_main(argv)
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except KeyboardInterrupt:
        print("orchestrate.py: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    sys.exit(main())
