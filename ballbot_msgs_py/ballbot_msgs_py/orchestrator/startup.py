"""Bounded start-up of a run: wait for the graph to come up, or say exactly what is missing.

A run gets ``start_timeout`` wall seconds (default 60) from the start of its first process to the
first ground truth, plus the time any of its nodes spends compiling CasADi functions (a cold
cache: tens of seconds, shown as it goes). The wait has three stages, each naming what it still
misses when the time is up:

1. the recorder subscribes to every topic of the run (``--bag`` only);
2. each controller subscribes to its plan and each ESO publishes its estimate;
3. the simulator, which waits for its ``/clock`` and ground-truth subscribers, publishes the
   first ground truth.

A node is *compiling* while a compiler runs as its descendant (read from ``/proc``, whatever
the node prints); the compile notices the nodes print (``nmpc_node: compiling ... (1/3)``) are
relayed from their logs to the orchestrator's stderr.
"""

from __future__ import annotations

import time
from collections import Counter
from pathlib import Path

from ballbot_msgs_py import topics
from ballbot_msgs_py.orchestrator.run_monitor import RECORDER_PREFIX, SCENARIO_TOPIC, robot_topic
from ballbot_msgs_py.orchestrator.supervisor import death_message

DEFAULT_START_TIMEOUT_S = 60.0
#: How a start-up deadline's failure begins (:meth:`StartupDeadline.describe`).
STARTUP_TIMEOUT_PREFIX = "start-up timed out"
#: Process names of a C tool chain at work (the driver and what it runs).
COMPILER_NAMES = ("cc", "gcc", "cc1", "cc1plus", "clang", "as", "ld", "collect2", "lto1")
#: How often the compiler scan of /proc runs [s].
SCAN_PERIOD_S = 0.25


def process_table() -> dict[int, tuple[int, str]]:
    """{pid: (parent pid, name)} of the live processes."""
    table = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        head, _, rest = stat.rpartition(")")
        fields = rest.split()
        if len(fields) > 1 and fields[0] != "Z":
            table[int(entry.name)] = (int(fields[1]), head.split("(", 1)[-1])
    return table


def _is_compiler(name: str) -> bool:
    return name in COMPILER_NAMES or "gcc" in name or "clang" in name


def compiling(pids: dict[str, int], table: dict[int, tuple[int, str]] | None = None) -> list[str]:
    """Names (keys of ``pids``) of the processes that have a compiler among their descendants."""
    table = process_table() if table is None else table
    busy = set()
    for pid, (_, name) in table.items():
        if not _is_compiler(name):
            continue
        seen = set()
        while pid in table and pid not in seen:
            seen.add(pid)
            pid = table[pid][0]
            for owner, root in pids.items():
                if pid == root:
                    busy.add(owner)
    return sorted(busy)


class StartupDeadline:
    """The start-up budget of one run; :meth:`expired` also relays compile notices.

    Parameters
    ----------
    timeout : float
        Wall seconds, not counting the time a node spends compiling.
    supervisor : Supervisor
        Whose children are watched.
    say : callable
        Prints one line to the user (nothing in ``--quiet`` mode).
    """

    def __init__(self, timeout: float, supervisor, say):
        self.timeout = float(timeout)
        self.supervisor = supervisor
        self.say = say
        self.start = time.monotonic()
        self.compile_s = 0.0
        self._last_scan = self.start
        self._offsets: dict[str, int] = {}

    def expired(self) -> bool:
        now = time.monotonic()
        if now - self._last_scan >= SCAN_PERIOD_S:
            running = {c.name: c.pid for c in self.supervisor.running()}
            if compiling(running):
                self.compile_s += now - self._last_scan
            self._last_scan = now
            self._relay_notices()
        return now - self.start > self.timeout + self.compile_s

    def describe(self) -> str:
        extra = f" (+ {self.compile_s:.0f} s compiling)" if self.compile_s >= 0.5 else ""
        return f"{STARTUP_TIMEOUT_PREFIX} after {self.timeout:g} s{extra}"

    def _relay_notices(self) -> None:
        for child in self.supervisor.children:
            path = child.log_path
            if path is None:
                continue
            try:
                with open(path, "rb") as f:
                    f.seek(self._offsets.get(child.name, 0))
                    data = f.read()
            except OSError:
                continue
            complete = data[: data.rfind(b"\n") + 1]
            self._offsets[child.name] = self._offsets.get(child.name, 0) + len(complete)
            for line in complete.decode(errors="replace").splitlines():
                if "compil" in line and ": " in line:
                    self.say(f"  {child.name}: {line.split(': ', 1)[1].strip()}")


def _listing(items: list[str], limit: int = 3) -> str:
    more = f" and {len(items) - limit} more" if len(items) > limit else ""
    return ", ".join(items[:limit]) + more


def wait_recorder(monitor, recorder, stop, deadline: StartupDeadline) -> str | None:
    """Stage 1: until the recorder subscribes to every topic of the run (announce_topics)."""
    wanted = monitor.announce_topics()
    try:
        while stop.signum is None:
            if recorder.poll() is not None:
                return death_message(recorder)
            missing = [t for t in wanted if not monitor.recorded(t)]
            if monitor.scenario_recorded() and not missing:
                return None
            if deadline.expired():
                missing = missing or [SCENARIO_TOPIC]
                return f"{deadline.describe()}: the recorder has not subscribed to {_listing(missing)}"
            time.sleep(0.05)
        return None
    finally:
        monitor.drop_announcements()


def _node(namespace: str, node: str) -> str:
    return f"{namespace}/{node}" if namespace else node


def wait_ready(monitor, scenario, supervisor, stop, deadline: StartupDeadline) -> str | None:
    """Stage 2: until every controller subscribes to its plan and every ESO publishes its
    estimate; a child's exit is a failure."""
    while stop.signum is None:
        dead = supervisor.exited()
        if dead:
            return death_message(dead[0])
        missing = []
        for s in scenario.robot_specs:
            if not monitor.plan_subscribers(s.namespace, "nmpc_node"):
                missing.append(f"{_node(s.namespace, 'nmpc_node')} has not subscribed to "
                               f"{monitor.plan_topics[s.namespace]}")
            if not monitor.estimate_published(s.namespace):
                missing.append(f"{_node(s.namespace, 'eso_node')} has not published "
                               f"{robot_topic(s.namespace, topics.ESTIMATE)}")
        if not missing:
            time.sleep(0.5)             # let the matches complete, then help volatile readers
            monitor.republish_plans()
            time.sleep(0.2)
            return None
        if deadline.expired():
            return f"{deadline.describe()}: {'; '.join(missing)}"
        time.sleep(0.05)
    return None


def expected_clock_subscribers(scenario, bag: bool) -> Counter:
    """{node name: /clock subscriptions} the sim waits for (its min_clock_subscribers)."""
    want = Counter()
    for s in scenario.robot_specs:
        want[_node(s.namespace, "obstacles_node")] += 2   # its subscription and its time source
        want[_node(s.namespace, "nmpc_node")] += 1        # its time source
    if bag:
        want["recorder"] += 1
    return want


def missing_for_first_truth(monitor, scenario, bag: bool) -> str:
    """What the simulator still waits for, by node: its /clock and ground-truth subscribers."""
    seen = Counter()
    for info in monitor.get_subscriptions_info_by_topic(topics.CLOCK):
        name = info.node_name
        if name.startswith(RECORDER_PREFIX):
            name = "recorder"
        else:
            name = _node(info.node_namespace.strip("/"), name)
        seen[name] += 1
    missing = [f"{name} ({n - seen[name]} of {n} missing)" if n > 1 else name
               for name, n in expected_clock_subscribers(scenario, bag).items() if seen[name] < n]
    parts = []
    if missing:
        parts.append(f"sim_node is waiting for /clock subscriptions of {_listing(missing)}")
    truth = robot_topic(scenario.robot_specs[0].namespace, topics.GROUND_TRUTH_STATE)
    if bag and not monitor.recorded(truth):
        parts.append(f"sim_node is waiting for the recorder to subscribe to {truth}")
    return "; ".join(parts) or "sim_node has published no ground truth yet"
