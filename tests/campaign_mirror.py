"""A campaign's scenarios through the in-process mirror (``tests/eso_closed_loop.py``), for sweeps.

Every run of a campaign spec, the plant and the disturbance of each scenario as the campaign
draws them, run without ROS: the plant RK4 at 1 ms with its own parameters, the ESO at 200 Hz,
the NMPC at 50 Hz. It is a screen, not the campaign: the graph run (``orchestrate.py campaign``)
is the measurement, and the mirror diverges from it on runs that end in a squeeze or a fall.

Usage::

    .venv/bin/python -m tests.campaign_mirror config/campaigns/safety.yaml \\
        [--variant use_cbf=true] [--set safety_margin=0.04] [--jobs 2] [--only crossing_004]

One JSON line per run on stdout, then a summary line per class.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parent.parent


def _plant(params_text: str):
    from ballbot_sim.dynamics import ModelParams
    doc = yaml.safe_load(params_text) if params_text else {}
    model = ((doc or {}).get("sim_node", {}).get("ros__parameters", {}).get("model", {}))
    return ModelParams().replace(**{k: (tuple(v) if isinstance(v, list) else v)
                                    for k, v in model.items()})


def _nmpc_overrides(params_text: str) -> dict:
    doc = yaml.safe_load(params_text) if params_text else {}
    nmpc = ((doc or {}).get("nmpc_node", {}).get("ros__parameters", {}).get("nmpc", {}))
    return dict(nmpc)


def _coerce(text: str):
    value = yaml.safe_load(text)
    return tuple(value) if isinstance(value, list) else value


def run_task(task_fields: dict, sets: dict) -> dict:
    """One campaign run in the mirror; ground-truth figures plus the run id."""
    from ballbot_control.nmpc.config import NmpcConfig
    from ballbot_msgs_py.scenario import scenario_from_mapping
    from tests.eso_closed_loop import run_scenario
    sc = scenario_from_mapping(yaml.safe_load(task_fields["scenario_text"]))
    overrides = _nmpc_overrides(task_fields["params_text"])
    from ballbot_control.reference.pacing import PacingConfig
    pacing = {k.removeprefix("pacing."): v for k, v in sets.items() if k.startswith("pacing.")}
    overrides.update({k: v for k, v in sets.items() if not k.startswith("pacing.")})
    config = NmpcConfig().replace(**overrides)
    out = run_scenario(sc, _plant(task_fields["params_text"]), config,
                       pacing=PacingConfig(**pacing))
    out["run_id"] = task_fields["run_id"]
    out["class"] = task_fields["class_name"]
    out["blocked"] = task_fields["blocked"]
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tests.campaign_mirror",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("spec")
    parser.add_argument("--variant", default="use_cbf=true",
                        help="run only the variant of this name (default use_cbf=true)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="an NmpcConfig field for every run, e.g. safety_margin=0.04, or a "
                             "PacingConfig field as pacing.FIELD, e.g. pacing.stop_lag=0")
    parser.add_argument("--only", action="append", default=[], metavar="PREFIX",
                        help="run ids starting with this (e.g. crossing_004)")
    parser.add_argument("--jobs", type=int, default=2)
    args = parser.parse_args(argv)
    from ballbot_msgs_py.campaign.plan import plan_runs
    from ballbot_msgs_py.campaign.spec import load_spec
    sets = {}
    for item in args.set:
        key, _, value = item.partition("=")
        sets[key.strip()] = _coerce(value)
    spec = load_spec(args.spec)
    with tempfile.TemporaryDirectory() as tmp:
        tasks = plan_runs(spec, tmp, ROOT / "config" / "model.yaml")
    tasks = [t for t in tasks if not args.variant or args.variant in t.variant]
    if args.only:
        tasks = [t for t in tasks if any(t.run_id.startswith(p) for p in args.only)]
    fields = [dict(run_id=t.run_id, class_name=t.class_name, blocked=t.blocked,
                   scenario_text=t.scenario_text, params_text=t.params_text) for t in tasks]
    results = []
    with ProcessPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        for res in pool.map(run_task, fields, [sets] * len(fields)):
            results.append(res)
            print(json.dumps(res), flush=True)
    by_class: dict[str, list[dict]] = {}
    for res in results:
        by_class.setdefault(res["class"], []).append(res)
    for name, rows in list(by_class.items()) + [("all", results)]:
        print(json.dumps(dict(
            summary=name, runs=len(rows),
            collisions=sum(r["clearance"] < 0 for r in rows),
            falls=sum(r["tilt"] > 20 for r in rows),
            over_speed=sum(r["speed"] > 1.0 for r in rows),
            min_clearance=min((r["clearance"] for r in rows), default=None),
            max_speed=max((r["speed"] for r in rows), default=None))), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
