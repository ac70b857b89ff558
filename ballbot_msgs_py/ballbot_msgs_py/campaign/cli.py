"""``ballbot campaign SPEC.yaml --out DIR``: generate, run, collect, summarize.

Layout of ``DIR``::

    campaign.yaml        the spec as run (with the seed used)
    runs/ID/             scenario.yaml, params.yaml, summary.json, result.json, logs/, run.log
    results.csv          one row per finished run (rebuilt after every run)
    summary.md           tables per class x variant, the worst runs, the plots
    success_rate.png, clearance.png, solve_time.png

Exit codes: 0 the campaign finished (failed runs are results, not errors); 2 bad input; 130
interrupted (finished runs are kept: the same command resumes).
"""

from __future__ import annotations

import argparse
import os
import secrets
import sys
import time
from collections.abc import Sequence
from pathlib import Path

BAGS = ("none", "failed", "all")
DEFAULT_DOMAIN_COUNT = 32


def default_jobs() -> int:
    """One run is 4-5 busy processes (sim, ESO, NMPC, obstacles, orchestrator): half the cores."""
    return max(1, (os.cpu_count() or 2) // 2)


def campaign_parser(prog: str = "campaign") -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=prog, description="Run a campaign: seeded, feasible random scenarios of several "
        "classes, each in every variant, each a real `ballbot run` (the whole graph in lockstep, "
        "its own ROS_DOMAIN_ID, localhost discovery), on a local pool or a Dask cluster. Writes "
        "results.csv, summary.md and PNG plots; an interrupted campaign resumes with the same "
        "command.",
        epilog="Exit codes: 0 finished (failed runs are results); 2 bad input; 130 interrupted.")
    p.add_argument("spec", metavar="SPEC.yaml", help="campaign file, e.g. config/campaigns/safety.yaml")
    p.add_argument("--out", required=True, metavar="DIR", help="campaign directory (resumable)")
    p.add_argument("--jobs", type=int, metavar="N",
                   help=f"concurrent runs of the local pool (default {default_jobs()}: half the "
                   "cores)")
    p.add_argument("--runs", type=int, metavar="N",
                   help="scenarios per class (overrides every class's runs)")
    p.add_argument("--seed", type=int, metavar="S", help="overrides the spec's seed")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="Dask scheduler (tcp://HOST:8786); default: a local pool")
    p.add_argument("--bags", choices=BAGS, default="none",
                   help="record a bag per run: none, failed (kept for runs without success), all")
    p.add_argument("--domain-base", type=int, metavar="N",
                   help="each run leases a free ROS_DOMAIN_ID of N..N+COUNT-1 on its host "
                   "(default: the range of `ballbot run`: 1..101 or $BALLBOT_DOMAIN_RANGE)")
    p.add_argument("--domain-count", type=int, metavar="COUNT", default=DEFAULT_DOMAIN_COUNT,
                   help=f"size of the --domain-base range (default {DEFAULT_DOMAIN_COUNT})")
    p.add_argument("--dry-run", action="store_true",
                   help="write the scenario and params files of every run, run nothing")
    p.add_argument("--variant", action="append", metavar="NAME",
                   help="run only this variant (its name in summary.md, e.g. use_cbf=true; "
                        "repeatable). Run ids stay those of the whole spec, so the same "
                        "command without --variant later runs the rest")
    return p


def _error(prog: str, text: str) -> int:
    print(f"{prog}: error: {text}", file=sys.stderr)
    return 2


def campaign_main(argv: Sequence[str] | None = None, prog: str = "campaign") -> int:
    args = campaign_parser(prog).parse_args(list(sys.argv[1:] if argv is None else argv))
    import dataclasses

    from ballbot_msgs_py.campaign.generator import GenerationError
    from ballbot_msgs_py.campaign.spec import load_spec
    from ballbot_msgs_py.errors import BallbotError
    from ballbot_msgs_py.orchestrator.domains import MAX_DOMAIN_ID
    from ballbot_msgs_py.resources import config_dir

    jobs = default_jobs() if args.jobs is None else args.jobs
    try:
        if jobs < 1:
            raise ValueError(f"--jobs: must be >= 1, got {jobs}")
        if args.runs is not None and args.runs < 0:
            raise ValueError(f"--runs: must be >= 0, got {args.runs}")
        if args.seed is not None and args.seed < 0:
            raise ValueError(f"--seed: must be >= 0, got {args.seed}")
        if args.domain_base is not None:
            high = args.domain_base + args.domain_count - 1
            if args.domain_count < 1 or not 0 <= args.domain_base <= high <= MAX_DOMAIN_ID:
                raise ValueError(f"--domain-base/--domain-count: domains {args.domain_base}.."
                                 f"{high} must lie in 0..{MAX_DOMAIN_ID}")
            if args.scheduler is None and jobs > args.domain_count:
                raise ValueError(f"--jobs {jobs} exceeds --domain-count {args.domain_count}")
        spec = load_spec(args.spec)
        if args.seed is not None:
            spec = dataclasses.replace(spec, seed=args.seed)
        from ballbot_msgs_py.campaign.plan import plan_runs
        out = Path(args.out).resolve()
        token = secrets.token_hex(6)
        tasks = plan_runs(spec, out, config_dir() / "model.yaml", args.runs, args.bags,
                          args.domain_base, args.domain_count, token)
        if args.variant:
            names = [v.name for v in spec.variant_list()]
            unknown = [v for v in args.variant if v not in names]
            if unknown:
                raise ValueError(f"--variant: {unknown[0]!r} is not a variant of "
                                 f"{spec.name}; its variants: {', '.join(names)}")
            tasks = [t for t in tasks if t.variant in args.variant]
    except (BallbotError, GenerationError, ValueError) as exc:
        return _error(prog, str(exc))
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        return _error(prog, f"--out: cannot create {out}: {exc}")
    (out / "campaign.yaml").write_text(
        f"# as run: {args.spec} with seed {spec.seed}\n" + Path(args.spec).read_text())
    if args.dry_run:
        for task in tasks:
            run_dir = Path(task.run_dir)
            run_dir.mkdir(parents=True, exist_ok=True)
            (run_dir / "scenario.yaml").write_text(task.scenario_text)
            if task.params_text:
                (run_dir / "params.yaml").write_text(task.params_text)
        print(f"{prog}: {len(tasks)} runs planned in {out}/runs (dry run)")
        return 0
    return _run(prog, spec, tasks, out, jobs, args.scheduler)


def _run(prog, spec, tasks, out, jobs, scheduler) -> int:
    from ballbot_msgs_py.campaign.execution import Collector, Progress, run_all

    collector = Collector(out, tasks, None)
    finished = collector.load_finished()
    pending = [t for t in tasks if t.run_id not in collector.results]
    engine = f"dask scheduler {scheduler}" if scheduler else f"local pool of {jobs} jobs"
    print(f"{prog} {spec.name}: {len(tasks)} runs ({len(finished)} already finished, "
          f"{len(pending)} to run) on a {engine}; seed {spec.seed}; output {out}",
          file=sys.stderr, flush=True)
    collector.progress = Progress(len(tasks), len(finished), passed=sum(
        bool(collector.results[r]["row"].get("success")) for r in finished))
    wall0 = time.monotonic()
    completed = True
    try:
        completed = run_all(pending, collector, jobs, scheduler,
                            say=lambda text: print(text, file=sys.stderr, flush=True))
    except KeyboardInterrupt:
        completed = False
    finally:
        collector.progress.close()
        wall = time.monotonic() - wall0
        collector.write_csv()
        write_summary(spec, collector.rows(), out, engine, wall, len(tasks), prog)
    if not completed:
        print(f"{prog}: interrupted; {len(collector.results)}/{len(tasks)} runs finished and "
              f"kept; run the same command to resume", file=sys.stderr)
        return 130
    return 0


def write_summary(spec, rows, out: Path, engine: str, wall_s: float, planned: int,
                  prog: str) -> None:
    """summary.md and the plots (a plotting failure costs the plots, not the table)."""
    from ballbot_msgs_py.campaign.results import summary_markdown, write_atomic

    plots: list[str] = []
    try:
        from ballbot_msgs_py.campaign.plots import write_plots
        plots = write_plots(rows, out) if rows else []
    except Exception as exc:     # noqa: BLE001 - the figures are optional, the table is not
        print(f"{prog}: warning: plots not written: {exc}", file=sys.stderr)
    notes = [f"spec `{spec.name}`, seed {spec.seed}: {len(rows)} of {planned} runs finished",
             f"executed on a {engine}; wall time of this invocation {wall_s:.0f} s "
             f"({wall_s / 60:.1f} min)"]
    write_atomic(out / "summary.md", summary_markdown(rows, spec.name, notes, plots,
                                                        spec.speed_limit_m_s))
