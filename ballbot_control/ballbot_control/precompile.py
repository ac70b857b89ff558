"""Compile every CasADi function a default run needs into the user's cache, ahead of time.

``python -m ballbot_control.precompile`` (run by ``make venv``) builds, from the installed
defaults (``model.yaml``, ``sim_node.yaml``, ``nmpc_node.yaml``):

* the simulator's RK4 over one control period (lockstep) and one measurement period (real
  time) with the paper's disturbance, and over one control period without disturbance;
* the ESO's two model evaluations;
* the NMPC's stage function with the CBF (the default) and without it (``--no-cbf``), and
  the two model evaluations between an estimate and its command (the latency compensation's
  RK4 step, the known acceleration).

They land in ``${XDG_CACHE_HOME:-~/.cache}/ballbot`` (:mod:`ballbot_msgs_py.codegen_cache`), so
the first ``make demo`` or node start-up loads them instead of compiling for tens of seconds.
A function already cached costs its code generation only (about a second). Pure: no rclpy.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from ballbot_control.eso.observer import EsoConfig, ExtendedStateObserver
from ballbot_control.nmpc.controller import Nmpc, NmpcConfig
from ballbot_msgs_py import codegen_cache
from ballbot_msgs_py.config import from_mapping
from ballbot_msgs_py.errors import BallbotError
from ballbot_msgs_py.params import load_parameter_files
from ballbot_msgs_py.resources import config_dir as installed_config_dir
from ballbot_sim.dynamics import BallbotModel, ModelParams
from ballbot_sim.sim_core import SimConfig, make_integrators

PROG = "precompile"


def _section(directory: Path, node: str, key: str | None = None) -> dict:
    values = load_parameter_files([directory / "model.yaml", directory / f"{node}.yaml"], node)
    return values.get(key, {}) if key else values


def default_jobs(directory: Path | None = None) -> list[tuple[str, int, Callable[[], object]]]:
    """``[(what, number of compiled functions, build)]`` for a default run's configuration."""
    directory = Path(directory) if directory is not None else installed_config_dir("ballbot_control")
    model_params = from_mapping(ModelParams, _section(directory, "sim_node", "model"), "model")
    sim = from_mapping(SimConfig, _section(directory, "sim_node"), "sim_node")
    nmpc = from_mapping(NmpcConfig, _section(directory, "nmpc_node", "nmpc"), "nmpc_node.nmpc")
    model = BallbotModel(model_params)

    def sim_job(disturbance: str, which: tuple[int, ...]):
        def build():
            functions = make_integrators(dataclasses.replace(sim, disturbance=disturbance, compile=True))
            for i in which:
                functions[i].warm()
        return build

    return [
        ("sim RK4, paper disturbance (control and measurement period)", 2, sim_job("paper", (1, 0))),
        ("sim RK4, no disturbance (control period)", 1, sim_job("none", (1,))),
        ("ESO model evaluations", 2, lambda: ExtendedStateObserver(model, EsoConfig())),
        ("NMPC stage function with the CBF, and its two model evaluations", 3,
         lambda: Nmpc(nmpc.replace(compile=True), model)),
        ("NMPC stage function without the CBF (--no-cbf)", 3,
         lambda: Nmpc(nmpc.replace(compile=True, use_cbf=False), model)),
    ]


def precompile(directory: Path | None = None, only: Sequence[str] = ()) -> dict[str, str]:
    """Build the default jobs (those whose description contains a word of ``only``, if given).

    Returns ``{function name: how it was served}`` (``cached``, ``built``, ``interpreted ...``).
    """
    jobs = [job for job in default_jobs(directory)
            if not only or any(word.lower() in job[0].lower() for word in only)]
    with codegen_cache.batch(sum(count for _, count, _ in jobs)) as served:
        for _, _, build in jobs:
            build()
    return dict(served)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog=PROG, description=__doc__.splitlines()[0],
        epilog=f"Cache: $BALLBOT_CACHE_DIR or ${{XDG_CACHE_HOME:-~/.cache}}/ballbot.")
    parser.add_argument("--config-dir", type=Path, default=None,
                        help="folder with model.yaml, sim_node.yaml, nmpc_node.yaml "
                             "(default: the installed defaults)")
    parser.add_argument("--only", nargs="+", default=(), metavar="WORD",
                        help="build only the jobs whose description contains WORD (sim, ESO, NMPC)")
    args = parser.parse_args(argv)
    start = time.monotonic()
    try:
        served = precompile(args.config_dir, args.only)
    except BallbotError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    built = sum(status == "built" for status in served.values())
    interpreted = [name for name, status in served.items() if status.startswith("interpreted")]
    print(f"{PROG}: {len(served)} functions ready in {codegen_cache.cache_dir()} ({built} built, "
          f"{len(served) - built - len(interpreted)} cached) in {time.monotonic() - start:.1f} s",
          file=sys.stderr)
    for name in interpreted:
        print(f"{PROG}: {name}: {served[name]}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
