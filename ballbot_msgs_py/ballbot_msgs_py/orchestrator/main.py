"""The ``ballbot`` command (also ``orchestrate.py`` in a source checkout): ``ballbot COMMAND``.

    run SCENARIO.yaml [--bag DIR] [--out DIR] [--realtime] [--no-cbf]
        [--no-disturbance-compensation] [--params FILE] [--domain-id N] [--duration S]
    report BAG [--scenario YAML] --out DIR
    demo [--out DIR]
    campaign SPEC.yaml --out DIR [--jobs N] [--runs N] [--seed S] [--scheduler ADDRESS]
        [--bags none|failed|all] [--domain-base N]
    record -o DIR (--topics T ... | --all) | play BAG [...] | info BAG
    bag record|play|info|reindex BAG

Commands are looked up in ``COMMANDS`` (name -> (module, function, summary)) and imported only
when run, so ``--help`` is fast and needs no ROS graph. Each function takes the remaining
arguments and a ``prog`` name and returns the exit code. Bad input: one line, non-zero exit.
"""

from __future__ import annotations

import importlib
import os
import sys

COMMANDS: dict[str, tuple[str, str, str]] = {
    "run": ("ballbot_msgs_py.orchestrator.cli", "run_main",
            "run one scenario: nodes as separate processes, optional bag, summary.json"),
    "report": ("ballbot_msgs_py.orchestrator.cli", "report_main",
               "figures and summary.json from a bag alone"),
    "demo": ("ballbot_msgs_py.orchestrator.cli", "demo_main",
             "the paper's section 4: three runs, bags, figures, a markdown table"),
    "campaign": ("ballbot_msgs_py.campaign.cli", "campaign_main",
                 "many generated scenarios as real runs: results.csv, summary.md, plots"),
    "record": ("ballbot_msgs_py.bag.cli", "record_main",
               "record topics into a rosbag2 MCAP bag"),
    "play": ("ballbot_msgs_py.bag.cli", "play_main",
             "replay a bag (directory or .mcap) into the graph"),
    "info": ("ballbot_msgs_py.bag.cli", "info_main",
             "print a bag's topics, types, counts and duration"),
    "bag": ("ballbot_msgs_py.bag.cli", "bag_main",
            "bag tools: record | play | info | reindex (rebuild an unfinished bag's index)"),
}


def usage(prog: str = "ballbot") -> str:
    width = max(len(name) for name in COMMANDS)
    lines = [f"usage: {prog} COMMAND [ARGS ...]", "", "commands:"]
    lines += [f"  {name:<{width}}  {summary}" for name, (_, _, summary) in COMMANDS.items()]
    lines += ["", f"Run '{prog} COMMAND --help' for the arguments of a command."]
    return "\n".join(lines)


def main(argv: list[str] | None = None, prog: str | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    prog = prog or os.path.basename(sys.argv[0] or "ballbot")
    if prog.endswith("main.py") or prog == "-m":
        prog = "ballbot"
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(usage(prog), file=sys.stdout if argv else sys.stderr)
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"{prog}: error: unknown command {name!r} "
              f"(one of: {', '.join(COMMANDS)})", file=sys.stderr)
        return 2
    module_name, function_name, _ = COMMANDS[name]
    function = getattr(importlib.import_module(module_name), function_name)
    try:
        return int(function(rest, prog=f"{prog} {name}") or 0)
    except KeyboardInterrupt:
        print(f"{prog} {name}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `orchestrate.py info BAG | head`: the reader left, not an error
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == "__main__":
    sys.exit(main())
