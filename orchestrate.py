#!/usr/bin/env python3
"""Front door of a source checkout: ``python orchestrate.py COMMAND [ARGS]`` is ``ballbot COMMAND``.

It puts the four package folders of this checkout on ``sys.path`` and calls the installed
command's own entry point, so both behave the same. ``COMMAND --help`` for each.
"""

import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
for package in ("ballbot_msgs_py", "ballbot_sim", "ballbot_control", "ballbot_obstacles"):
    sys.path.insert(0, str(HERE / package))

from ballbot_msgs_py.orchestrator.main import main  # noqa: E402  (needs the path above)

if __name__ == "__main__":
    sys.exit(main(prog="orchestrate.py"))
