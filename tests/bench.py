"""`make bench`: run every tests/bench_<area>.py, print their tables and write out/bench.json.

Each area module exposes ``run(quick: bool = False) -> dict`` and prints its own markdown table.
Benchmarks measure; they never assert. Run: ``python -m tests.bench [--quick] [--only AREA]``.
"""

from __future__ import annotations

import argparse
import importlib
import json
import platform
import sys
import time
import traceback
from pathlib import Path

from tests.ros_harness import isolate_environment

AREAS = ("sim", "eso", "nmpc", "nmpc_qp", "obstacles", "bag", "messaging", "closed_loop", "foxglove")
#: Areas run only when named with --only: nmpc_baselines takes about 4 minutes on this 2-core
#: machine, 9 with an empty compile cache (its compiled IPOPT alone builds for 2.5 minutes).
EXTRA_AREAS = ("nmpc_baselines",)


def machine() -> dict:
    import os
    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version()}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tests.bench", description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="out/bench.json", help="where to write the JSON figures")
    parser.add_argument("--quick", action="store_true", help="fewer repetitions (smoke run)")
    parser.add_argument("--only", action="append", choices=AREAS + EXTRA_AREAS, help="run only these areas")
    parser.add_argument("--soak", action="store_true", help="run the 10-minute soak instead")
    args = parser.parse_args(argv)
    isolate_environment()
    results: dict = {"machine": machine(), "started": time.strftime("%Y-%m-%dT%H:%M:%S")}
    areas = ("soak",) if args.soak else (args.only or AREAS)
    failed = []
    for area in areas:
        try:
            module = importlib.import_module(f"tests.bench_{area}")
        except ModuleNotFoundError as exc:
            if exc.name == f"tests.bench_{area}":
                print(f"\n## {area}: no benchmark module yet (tests/bench_{area}.py)")
                continue
            raise
        print(f"\n## {area}\n", flush=True)
        started = time.monotonic()
        try:
            results[area] = module.run(quick=args.quick)
        except KeyboardInterrupt:
            print("interrupted", file=sys.stderr)
            break
        except Exception as exc:  # a broken benchmark is reported, the others still run
            traceback.print_exc()
            results[area] = {"error": f"{type(exc).__name__}: {exc}"}
            failed.append(area)
        results.setdefault(area, {})["wall_s"] = round(time.monotonic() - started, 1)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(results, indent=2, default=float))
    print(f"\nwrote {out}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
