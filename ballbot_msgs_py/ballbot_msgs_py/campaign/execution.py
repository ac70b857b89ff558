"""Send runs to a local pool or a Dask cluster and collect their results as they complete.

Both engines are used through the same futures interface (submit, then ``as_completed``), so
there is no dispatcher here: the local pool is a ``concurrent.futures.ThreadPoolExecutor`` whose
threads each wait on one ``ballbot run`` subprocess; ``--scheduler`` sends the same
:func:`~ballbot_msgs_py.campaign.runner.execute` calls to ``distributed.Client.submit``.

Each finished run is written at once (``runs/ID/result.json``, then ``results.csv`` rebuilt),
so an interrupted campaign keeps everything that finished. Ctrl-C (or SIGTERM) stops the
campaign: queued runs are cancelled and running ones get SIGINT, which stops their nodes.
"""

from __future__ import annotations

import concurrent.futures
import json
import signal
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from ballbot_msgs_py.campaign.plan import task_fingerprint
from ballbot_msgs_py.campaign.results import csv_text, load_results, write_atomic
from ballbot_msgs_py.campaign.runner import RunTask, execute, request_stop


class Progress:
    """A progress bar with ETA and pass/fail counts on a TTY; one plain line per run otherwise."""

    def __init__(self, total: int, already: int, stream=None, tty: bool | None = None,
                 passed: int = 0):
        """``already`` runs finished before (``passed`` of them with success)."""
        self.stream = stream or sys.stderr
        self.tty = self.stream.isatty() if tty is None else tty
        self.total, self.done, self.already = total, already, already
        self.passed, self.failed = passed, already - passed
        self.t0 = time.monotonic()

    def eta(self) -> str:
        fresh = self.done - self.already
        if fresh <= 0:
            return "?"
        left = (time.monotonic() - self.t0) / fresh * (self.total - self.done)
        return f"{int(left // 60)}m{int(left % 60):02d}s"

    def update(self, row: dict) -> None:
        self.done += 1
        if row.get("success"):
            self.passed += 1
        else:
            self.failed += 1
        counts = f"pass {self.passed} fail {self.failed}"
        if self.tty:
            width = 30
            filled = int(width * self.done / max(self.total, 1))
            text = (f"\r[{'#' * filled}{'.' * (width - filled)}] {self.done}/{self.total} "
                    f"{counts}  ETA {self.eta()}  {row['run_id']}: {row['status']}\x1b[K")
            print(text, end="", file=self.stream, flush=True)
        else:
            clearance = row.get("min_clearance_m")
            extra = f", clearance {clearance:.3f} m" if clearance is not None else ""
            reason = f" ({row['reason']})" if row.get("reason") else ""
            print(f"[{self.done}/{self.total}] {row['run_id']}: {row['status']}{reason}, "
                  f"{'success' if row.get('success') else 'no success'}{extra}; {counts}, "
                  f"ETA {self.eta()}", file=self.stream, flush=True)

    def close(self) -> None:
        if self.tty:
            print(file=self.stream, flush=True)


def _crashed(task: RunTask, exc: BaseException) -> dict:
    """The result of a run whose worker raised (a lost Dask worker, an import error...)."""
    from ballbot_msgs_py.campaign.results import row_from_summary
    row = row_from_summary(task, "crashed", f"worker error: {type(exc).__name__}: {exc}", None,
                           0.0)
    return {"row": row, "summary": None, "host": None, "domain": None, "run_dir": task.run_dir,
            "command": ""}


class Collector:
    """Writes each result as it arrives and keeps results.csv complete and ordered."""

    def __init__(self, out_dir: Path, tasks: Sequence[RunTask], progress: Progress | None):
        self.out_dir = Path(out_dir)
        self.order = [t.run_id for t in tasks]
        self.tasks = {t.run_id: t for t in tasks}
        self.progress = progress
        self.results: dict[str, dict] = {}

    def load_finished(self) -> list[str]:
        """Finished runs of an earlier (interrupted) campaign in this directory, kept as they are."""
        for run_id, result in load_results(self.out_dir, self.order).items():
            if result.get("fingerprint") == task_fingerprint(self.tasks[run_id]):
                self.results[run_id] = result
        return list(self.results)

    def add(self, task: RunTask, result: dict) -> None:
        if result["row"]["status"] == "interrupted":
            return                      # not finished: a resumed campaign runs it again
        result["fingerprint"] = task_fingerprint(task)
        run_dir = self.out_dir / "runs" / task.run_id
        run_dir.mkdir(parents=True, exist_ok=True)
        # a remote worker without the shared directory wrote its files elsewhere: keep the inputs
        for name, text in (("scenario.yaml", task.scenario_text), ("params.yaml", task.params_text)):
            if text and not (run_dir / name).exists():
                (run_dir / name).write_text(text)
        if result.get("summary") is not None and not (run_dir / "summary.json").exists():
            (run_dir / "summary.json").write_text(json.dumps(result["summary"], indent=2) + "\n")
        write_atomic(run_dir / "result.json", json.dumps(result, indent=2) + "\n")
        self.results[task.run_id] = result
        self.write_csv()
        if self.progress is not None:
            self.progress.update(result["row"])

    def rows(self) -> list[dict]:
        return [self.results[r]["row"] for r in self.order if r in self.results]

    def write_csv(self) -> None:
        write_atomic(self.out_dir / "results.csv", csv_text(self.rows()))


class _Interrupt(Exception):
    pass


def _raise_interrupt(signum, _frame):
    raise _Interrupt(signum)


def run_all(tasks: Sequence[RunTask], collector: Collector, jobs: int,
            scheduler: str | None = None, say: Callable[[str], None] = print) -> bool:
    """Run ``tasks`` (the unfinished ones) to completion; False when interrupted.

    Parameters
    ----------
    tasks : runs to execute.
    collector : receives each result as it completes.
    jobs : local pool size (ignored with a scheduler: the cluster's workers decide).
    scheduler : ``tcp://HOST:PORT`` of a Dask scheduler, or None for the local pool.
    """
    if not tasks:
        return True
    token = tasks[0].token
    old = signal.signal(signal.SIGTERM, _raise_interrupt)
    # a campaign started in the background of a script inherits SIGINT ignored (POSIX shells
    # do that to `cmd &`), and Python then installs no KeyboardInterrupt for it: a supervisor's
    # `kill -INT` would be lost, and the campaign ran to its end (measured)
    old_int = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        if scheduler:
            return _run_dask(tasks, collector, scheduler, token, say)
        return _run_local(tasks, collector, jobs, token)
    finally:
        signal.signal(signal.SIGTERM, old)
        signal.signal(signal.SIGINT, old_int)


def _run_local(tasks, collector, jobs, token) -> bool:
    pool = concurrent.futures.ThreadPoolExecutor(max_workers=jobs,
                                                 thread_name_prefix="ballbot-run")
    futures = {pool.submit(execute, t): t for t in tasks}
    collected = set()
    try:
        for future in concurrent.futures.as_completed(futures):
            task = futures[future]
            try:
                result = future.result()
            except Exception as exc:    # execute() never raises; a bug must not stop the rest
                result = _crashed(task, exc)
            collector.add(task, result)
            collected.add(future)
        return True
    except (KeyboardInterrupt, _Interrupt):
        request_stop(token)
        for future in futures:
            future.cancel()
        # running runs see the stop, SIGINT their `ballbot run` and return within its grace;
        # the ones already collected are not reported twice
        running = [f for f in futures if not f.cancelled() and f not in collected]
        for future in concurrent.futures.as_completed(running):
            if future.exception() is None and future.result()["row"]["status"] != "interrupted":
                collector.add(futures[future], future.result())
        return False
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _run_dask(tasks, collector, scheduler, token, say) -> bool:
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise SystemExit("--scheduler needs the dask and distributed packages "
                         "(pip install -r requirements.txt)") from None
    client = Client(scheduler, timeout="30s")
    try:
        workers = client.scheduler_info().get("workers", {})
        say(f"dask scheduler {scheduler}: {len(workers)} workers, "
            f"{sum(w.get('nthreads', 1) for w in workers.values())} threads")
        futures = {}
        for task in tasks:
            future = client.submit(execute, task, key=f"ballbot-run-{token}-{task.run_id}",
                                   pure=False, retries=0)
            futures[future] = task
        try:
            for future in as_completed(list(futures)):
                task = futures[future]
                try:
                    result = future.result()
                except Exception as exc:
                    result = _crashed(task, exc)
                collector.add(task, result)
            return True
        except (KeyboardInterrupt, _Interrupt):
            client.cancel(list(futures))
            client.run(request_stop, token)     # running runs stop their nodes, on every worker
            return False
    finally:
        client.close()
