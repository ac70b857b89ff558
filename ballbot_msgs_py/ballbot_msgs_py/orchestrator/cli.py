"""Argument parsing of ``orchestrate.py run``, ``report`` and ``demo`` (the bag commands live in
:mod:`ballbot_msgs_py.bag.cli`). Each ``*_main(argv, prog) -> int`` returns the exit code.

Imports of ROS and matplotlib are deferred, so ``--help`` is fast and needs no graph.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from ballbot_msgs_py.orchestrator.scheduling import DEFAULT_REALTIME_PRIORITY


def run_parser(prog: str = "run") -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=prog, description="Start the simulator, ESO, NMPC and obstacle nodes as separate "
        "processes, publish the scenario's reference on ballbot/plan (nav_msgs/Path, the "
        "interface an external planner uses), stop at the end of the scenario's duration and "
        "summarize.",
        epilog="Exit codes: 0 the run completed with every node healthy (a collision is reported "
        "in the summary, not in the exit code); 1 a node died (it is named with its exit code); "
        "2 bad input; 130 interrupted (Ctrl-C/SIGTERM; the bag is finalized).")
    p.add_argument("scenario", metavar="SCENARIO.yaml", help="config/scenarios/*.yaml")
    p.add_argument("--bag", metavar="DIR", help="record every topic to a rosbag2 MCAP bag")
    p.add_argument("--out", metavar="DIR", help="write DIR/summary.json (and DIR/logs/)")
    p.add_argument("--realtime", action="store_true",
                   help="pace the simulator to the wall clock (default: lockstep)")
    p.add_argument("--no-cbf", action="store_true", help="ablation: controller without CBF")
    p.add_argument("--no-disturbance-compensation", action="store_true",
                   help="ablation: controller ignores the ESO's disturbance estimate")
    p.add_argument("--params", metavar="FILE",
                   help="parameter overrides in 'node_name: ros__parameters:' form")
    p.add_argument("--domain-id", type=int, metavar="N",
                   help="ROS_DOMAIN_ID of the run (default: a free one, held for the run: "
                        "not used by another ballbot run nor by any DDS participant on this "
                        "host, from 1..101 or $BALLBOT_DOMAIN_RANGE=A-B)")
    p.add_argument("--duration", type=float, metavar="S",
                   help="sim time to run [s] (default: the scenario's duration)")
    p.add_argument("--discovery-range", default="LOCALHOST",
                   choices=("LOCALHOST", "SUBNET", "SYSTEM_DEFAULT", "OFF"),
                   help="ROS_AUTOMATIC_DISCOVERY_RANGE of the run (default LOCALHOST)")
    p.add_argument("--foxglove", type=int, nargs="?", const=8765, default=None, metavar="PORT",
                   help="also serve the run live to Foxglove on ws://127.0.0.1:PORT "
                   "(default 8765; see foxglove_bridge --help)")
    p.add_argument("--start-timeout", type=float, default=60.0, metavar="S",
                   help="give up when the graph is not running after S wall seconds, plus the "
                        "time nodes spend compiling (default %(default)g); the error names the "
                        "node and the subscription that is missing")
    p.add_argument("--realtime-priority", type=int, default=DEFAULT_REALTIME_PRIORITY, metavar="N",
                   help="with --realtime: run the sim, ESO, NMPC and obstacle nodes under "
                        "SCHED_FIFO at priority N, 1..99 (default %(default)s, as ros2_control); 0 "
                        "keeps the normal policy. Needs root, CAP_SYS_NICE or an rtprio limit; "
                        "without it the run warns and goes on at the normal policy")
    p.add_argument("--quiet", action="store_true", help="no progress line and no summary table")
    return p


def run_main(argv: Sequence[str] | None = None, prog: str = "run") -> int:
    args = run_parser(prog).parse_args(list(sys.argv[1:] if argv is None else argv))
    from ballbot_msgs_py.orchestrator.run_command import RunOptions, run
    return run(RunOptions(
        scenario_path=args.scenario, bag=args.bag, out=args.out, realtime=args.realtime,
        no_cbf=args.no_cbf, no_disturbance_compensation=args.no_disturbance_compensation,
        params=args.params, domain_id=args.domain_id, duration=args.duration,
        discovery_range=args.discovery_range, quiet=args.quiet, foxglove=args.foxglove,
        start_timeout=args.start_timeout, realtime_priority=args.realtime_priority))


def report_parser(prog: str = "report") -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=prog, description="PNG figures (x-y trajectory with obstacles and reference, x(t) "
        "and y(t) against the reference, CBF value per obstacle, Euler angles true vs ESO, "
        "wheel torques, solve time) and summary.json, from a bag alone.")
    p.add_argument("bag", metavar="BAG", help="bag directory or .mcap file")
    p.add_argument("--scenario", metavar="YAML",
                   help="scenario file (default: the one recorded in the bag)")
    p.add_argument("--out", metavar="DIR", required=True, help="output directory")
    p.add_argument("--animate", action="store_true",
                   help="also write animation.gif (and animation.mp4 where ffmpeg is present): "
                   "robot, tilt arrow, obstacles with their predictions, predicted path")
    p.add_argument("--frames", type=int, default=150, metavar="N",
                   help="at most N animation frames, evenly spaced over the run (150)")
    return p


def report_main(argv: Sequence[str] | None = None, prog: str = "report") -> int:
    args = report_parser(prog).parse_args(list(sys.argv[1:] if argv is None else argv))
    from ballbot_msgs_py.analysis.report import main_report
    return main_report(args.bag, args.scenario, args.out, animate=args.animate,
                       max_frames=args.frames)


def demo_parser(prog: str = "demo") -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=prog, description="Reproduce the paper's section 4 (what `make demo` runs): "
        "paper_static, paper_moving and paper_static --no-cbf in lockstep with bags, their "
        "figures, and a markdown table of the three summaries.")
    p.add_argument("--out", default="out", metavar="DIR", help="output directory (out)")
    p.add_argument("--domain-id", type=int, metavar="N", help="ROS_DOMAIN_ID of the runs")
    return p


def demo_main(argv: Sequence[str] | None = None, prog: str = "demo") -> int:
    args = demo_parser(prog).parse_args(list(sys.argv[1:] if argv is None else argv))
    from ballbot_msgs_py.orchestrator.demo import main_demo
    return main_demo(args.out, domain_id=args.domain_id)
