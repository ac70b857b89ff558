#!/usr/bin/env python3
"""ballbot front door: ``python orchestrate.py COMMAND [ARGS]``; ``COMMAND --help`` for each.

    run SCENARIO.yaml [--bag DIR] [--out DIR] [--realtime] [--no-cbf]
        [--no-disturbance-compensation] [--params FILE] [--domain-id N] [--duration S]
    report BAG [--scenario YAML] --out DIR
    demo [--out DIR]
    record -o DIR (--topics T ... | --all) | play BAG [...] | info BAG

Commands are looked up in ``COMMANDS`` (name -> (module, function, summary)) and imported only
when run, so ``--help`` is fast and needs no ROS graph. Each function takes the remaining
arguments and a ``prog`` name and returns the exit code. Bad input: one line, non-zero exit.
"""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

COMMANDS: dict[str, tuple[str, str, str]] = {
    "run": ("ballbot_msgs_py.orchestrate_cli", "run_main",
            "run one scenario: nodes as separate processes, optional bag, summary.json"),
    "report": ("ballbot_msgs_py.orchestrate_cli", "report_main",
               "figures and summary.json from a bag alone"),
    "demo": ("ballbot_msgs_py.orchestrate_cli", "demo_main",
             "the paper's section 4: three runs, bags, figures, a markdown table"),
    "record": ("ballbot_msgs_py.bag_cli", "record_main",
               "record topics into a rosbag2 MCAP bag"),
    "play": ("ballbot_msgs_py.bag_cli", "play_main",
             "replay a bag (directory or .mcap) into the graph"),
    "info": ("ballbot_msgs_py.bag_cli", "info_main",
             "print a bag's topics, types, counts and duration"),
}


def usage() -> str:
    width = max(len(name) for name in COMMANDS)
    lines = ["usage: orchestrate.py COMMAND [ARGS ...]", "", "commands:"]
    lines += [f"  {name:<{width}}  {summary}" for name, (_, _, summary) in COMMANDS.items()]
    lines += ["", "Run 'orchestrate.py COMMAND --help' for the arguments of a command."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(usage(), file=sys.stdout if argv else sys.stderr)
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"orchestrate.py: error: unknown command {name!r} "
              f"(one of: {', '.join(COMMANDS)})", file=sys.stderr)
        return 2
    module_name, function_name, _ = COMMANDS[name]
    function = getattr(importlib.import_module(module_name), function_name)
    try:
        return int(function(rest, prog=f"orchestrate.py {name}") or 0)
    except KeyboardInterrupt:
        print(f"orchestrate.py {name}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `orchestrate.py info BAG | head`: the reader left, not an error
        import os
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == "__main__":
    sys.exit(main())
