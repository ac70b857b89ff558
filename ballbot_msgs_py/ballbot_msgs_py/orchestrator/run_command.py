"""``orchestrate.py run``: start the graph of one scenario, watch it, stop it, summarize it.

Order of events:

1. Validate the scenario and options (one line and exit 2 on any problem).
2. Start the orchestrator's own node (:class:`~ballbot_msgs_py.orchestrator.run_monitor.RunMonitor`): it
   publishes each robot's plan and the scenario text, latched.
3. With ``--bag``, start the recorder and give it a moment to come up.
4. Start, per robot, the obstacle node, the ESO and the controller, and wait until each
   controller subscribes to its plan. Then start the simulator, which drives sim time.
5. Watch: the simulator's clean exit (exit code 0 at the end of ``duration``) ends the run. Any
   other child's exit, or the simulator's with a non-zero code, is a failure: the node and its
   exit code are named. Ctrl-C, SIGTERM or SIGHUP (the terminal closed) stop the run. Should
   the orchestrator be killed outright, every child stops on its own within 2 s and the recorder
   finalizes the bag (:mod:`ballbot_msgs_py.lifeline`).
6. Stop the nodes, then the recorder (which finalizes the bag), write ``summary.json``.

Exit codes: 0 completed with every node healthy (collision or not), 1 a node died or failed to
start, 2 bad input, 130 interrupted.
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import sys
import threading
import time
from pathlib import Path

from ballbot_msgs_py.errors import BallbotError, ConfigError
from ballbot_msgs_py.orchestrator import scheduling
from ballbot_msgs_py.orchestrator.domains import MAX_DOMAIN_ID, acquire_domain
from ballbot_msgs_py.orchestrator.run_setup import (DISCOVERY_RANGES, RunOptions, bridge_argv,
                                                    check_params_file, child_env,
                                                    default_domain, node_argv, recorder_argv)
from ballbot_msgs_py.orchestrator.run_table import format_table
from ballbot_msgs_py.orchestrator.startup import (STARTUP_TIMEOUT_PREFIX, StartupDeadline,
                                                  missing_for_first_truth, wait_ready,
                                                  wait_recorder)
from ballbot_msgs_py.orchestrator.supervisor import (Supervisor, abort_stacks, death_message,
                                                     describe_exit)

__all__ = ["RunOptions", "run", "raise_chain", "chain_priority", "chain_policies",
           "CONTROL_CHAIN", "EXIT_OK", "EXIT_NODE_FAILED", "EXIT_USAGE", "EXIT_INTERRUPTED"]

EXIT_OK, EXIT_NODE_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130
#: niceness of the recorder in a run (the nodes run at the orchestrator's own)
RECORDER_NICE = 10
#: the processes a real-time run schedules under SCHED_FIFO (orchestrator.scheduling), each
#: this much below --realtime-priority: short, periodic work above long work, as a driver sits
#: above its controller. Equal priorities do not preempt each other under SCHED_FIFO, so a
#: 2.5 ms solve would hold off the simulator's 5 ms tick on its core
CONTROL_CHAIN = {"sim_node": 0, "eso_node": 1, "obstacles_node": 2, "nmpc_node": 3}


#: niceness of the Foxglove bridge: a viewer must never take CPU from the control loop
BRIDGE_NICE = 10
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


class _Stop:
    """Set by SIGINT/SIGTERM/SIGHUP."""

    def __init__(self):
        self.signum: int | None = None

    def __call__(self, signum, _frame):
        self.signum = signum


def _print(text: str = "", file=None, end: str = "\n") -> None:
    """print() that survives a closed terminal (SIGHUP: writes fail with EIO) and a closed pipe."""
    try:
        print(text, file=file or sys.stdout, end=end, flush=True)
    except (OSError, ValueError):
        pass


def _say(options: RunOptions, text: str) -> None:
    if not options.quiet:
        _print(text, file=sys.stderr)


def run(options: RunOptions) -> int:
    """Run one scenario; return the process exit code (see the module docstring)."""
    from ballbot_msgs_py.scenario import load_scenario
    try:
        scenario = load_scenario(options.scenario_path)
        if options.params:
            check_params_file(options.params)
        if options.duration is not None and not options.duration > 0:
            raise ConfigError(f"--duration: must be > 0 s, got {options.duration}")
        if options.domain_id is not None and not 0 <= options.domain_id <= MAX_DOMAIN_ID:
            raise ConfigError(f"--domain-id: must be in 0..{MAX_DOMAIN_ID}, "
                              f"got {options.domain_id}")
        try:
            scheduling.check_priority(options.realtime_priority)
        except ValueError as exc:
            raise ConfigError(f"--realtime-priority: {exc}") from None
        if not options.start_timeout > 0:
            raise ConfigError(f"--start-timeout: must be > 0 s, got {options.start_timeout}")
        if options.discovery_range not in DISCOVERY_RANGES:
            raise ConfigError(f"--discovery-range: must be one of {', '.join(DISCOVERY_RANGES)}")
        if options.foxglove is not None and not 1 <= options.foxglove <= 65535:
            raise ConfigError(f"--foxglove: port must be in 1..65535, got {options.foxglove}")
        if options.bag and Path(options.bag).exists() and any(Path(options.bag).iterdir()):
            raise ConfigError(f"--bag: {options.bag} exists and is not empty")
        # last: the domain stays taken until the run (and its last child) is gone
        lease = acquire_domain(default_domain(options.domain_id))
    except BallbotError as exc:
        print(f"orchestrate.py run: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    try:
        return _run_in_domain(dataclasses.replace(options, domain_id=lease.domain_id), scenario,
                              lease.fd)
    finally:
        lease.release()


def _run_in_domain(options: RunOptions, scenario, lease_fd: int) -> int:
    scenario_path = str(Path(options.scenario_path).resolve())
    duration = options.duration if options.duration is not None else scenario.duration
    env = child_env(options)
    os.environ.update({k: env[k] for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE")
                       if k in env})
    out_dir = Path(options.out) if options.out else None
    if out_dir is not None:
        log_dir = out_dir / "logs"
    elif options.bag:
        log_dir = Path(options.bag).parent / (Path(options.bag).name + "_logs")
    else:
        log_dir = Path(os.environ.get("TMPDIR", "/tmp")) / f"ballbot_run_{os.getpid()}"
    stop = _Stop()
    old = {s: signal.signal(s, stop) for s in STOP_SIGNALS}
    try:
        return _run(scenario, scenario_path, duration, options, env, out_dir, log_dir, stop,
                    lease_fd)
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)


def _run(scenario, scenario_path, duration, options, env, out_dir, log_dir, stop,
         lease_fd) -> int:
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    from ballbot_msgs_py.node_runtime import make_executor

    from ballbot_msgs_py.analysis.run_metrics import build_summary
    from ballbot_msgs_py.orchestrator.run_monitor import RunMonitor

    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    monitor = RunMonitor(scenario, Path(scenario_path).read_text())
    # the EventsExecutor: the monitor took 30 % of a core on the single-threaded one, next to
    # nodes that need the CPU (2 cores here)
    executor = make_executor()
    executor.add_node(monitor)
    spinning = threading.Event()
    spinning.set()

    def spin() -> None:
        while spinning.is_set():
            executor.spin_once(timeout_sec=0.05)

    spinner = threading.Thread(target=spin, daemon=True)
    spinner.start()
    sup = Supervisor(log_dir, env=env, cwd=Path.cwd(), pass_fds=(lease_fd,))
    recorder = None
    nodes = []
    failure: str | None = None
    interrupted = False
    wall0 = time.monotonic()
    t_sim_start = None
    policies: dict = {}
    deadline = StartupDeadline(options.start_timeout, sup, lambda line: _say(options, line))
    try:
        if options.bag:
            # below the nodes: a chunk write must not delay a command (real-time soak: 19
            # deadline misses in 600 s with the recorder at the nodes' priority)
            recorder = sup.start("recorder", recorder_argv(options.bag), nice=RECORDER_NICE)
            failure = wait_recorder(monitor, recorder, stop, deadline)
        if failure is None and options.foxglove is not None:
            # before the nodes, so a viewer can connect while they start; niced like the recorder
            bridge = sup.start("foxglove_bridge", bridge_argv(options.foxglove), nice=BRIDGE_NICE)
            nodes.append(bridge)
            _say(options, f"Foxglove: open a Foxglove WebSocket connection to "
                          f"ws://127.0.0.1:{options.foxglove}")
        specs = scenario.robot_specs
        # only in real time: a lockstep chain waits on itself, not on the wall clock
        fifo_priority = options.realtime_priority if options.realtime else 0

        def start_nodes(kinds):
            for i, spec in enumerate(specs):
                others = tuple(o for j, o in enumerate(specs) if j != i)
                for node in kinds:
                    name = f"{spec.namespace}/{node}" if spec.namespace else node
                    nodes.append(sup.start(name, node_argv(node, spec.namespace, options,
                                                           scenario_path, duration, others,
                                                           scenario)))
        # Controllers and ESOs first (the controllers hold their plans, and discovery between
        # ESO and controller is done before sim time starts: an ESO started after the sim
        # once left t = 0 unanswered for 2.5 s), then the sim. The sim also waits for the
        # monitor and the recorder (min_ground_truth_subscribers), and re-sends t = 0 until
        # the chain answers. Not the sim at once beside the others, even with t = 0 held until
        # the graph is ready: its own start-up (1.6-2.7 s) is what gives each controller time
        # to discover the obstacle publisher; without it 2 of 7 runs solved t = 0 without
        # obstacles (the controller waits for the obstacles of t_k only once it sees their
        # publisher), and lockstep results then depend on the load.
        if failure is None:
            start_nodes(("obstacles_node", "nmpc_node", "eso_node"))
            failure = wait_ready(monitor, scenario, sup, stop, deadline)
        sim = None
        if failure is None and stop.signum is None:
            sim = sup.start("sim_node", node_argv("sim_node", "", options, scenario_path,
                                                  duration, scenario=scenario))
            nodes.append(sim)
            t_sim_start = time.monotonic()
            _say(options, f"run {scenario.name}: {len(sup.children)} processes, "
                          f"{duration:g} s of sim time, "
                          f"{'real time' if options.realtime else 'lockstep'}, ROS domain "
                          f"{options.domain_id}; logs in {log_dir}")

            def on_first_truth() -> None:
                if fifo_priority:
                    raise_chain(nodes, fifo_priority)
                policies.update(chain_policies(nodes))

            failure = _watch(monitor, sup, sim, stop, options, deadline, on_first_truth)
        interrupted = stop.signum is not None and failure is None
        _await_last_truth(monitor, duration if sim is not None and failure is None else None)
        if failure is not None and failure.startswith(STARTUP_TIMEOUT_PREFIX):
            # a node the start-up waited for in vain that has not logged a line is stuck before
            # its handlers, where SIGINT or the default SIGTERM would end it without a word:
            # abort it, so it writes where it is
            sup.abort([c for c in sup.running() if c.name in failure and not c.log_tail(1)])
    finally:
        # Everyone at once (bounded exit time); the recorder gets longer to finalize the bag.
        sup.stop_all(timeout=1.5, order=list(reversed(nodes)) + ([recorder] if recorder else []),
                     timeouts={"recorder": 3.0})
        # Wall time of the simulation itself: between the first and the last ground truth, so
        # neither the nodes' start-up (compilation, discovery) nor the shutdown tail counts.
        sim_span, wall, _ = monitor.truth_timing()
        truth, est, diags = monitor.snapshot()
        spinning.clear()
        spinner.join(timeout=2.0)
        executor.shutdown()
        monitor.destroy_node()
        rclpy.try_shutdown()
    for child in sup.aborted:
        # where it was stuck, for a report: a wedged process cannot say so itself
        stacks = abort_stacks(child)
        _print(f"orchestrate.py run: warning: {child.name} did not stop on SIGINT or SIGTERM "
               "and was aborted; " + (f"its Python stacks then:\n{stacks}" if stacks else
                                      "it wrote no Python stack (stopped, or not in Python yet)"),
               file=sys.stderr)
    salvaged = salvage_bag(options.bag, recorder.poll()) if recorder is not None else None
    if salvaged:
        _print(f"orchestrate.py run: warning: {salvaged}", file=sys.stderr)
    summary = build_summary(scenario, truth, est, diags, wall, sim_span_s=sim_span)
    summary["total_wall_time_s"] = time.monotonic() - wall0
    summary["status"] = "failed" if failure else ("interrupted" if interrupted else "completed")
    summary["mode"] = "realtime" if options.realtime else "lockstep"
    summary["scheduling"] = {name: f"{policy} {prio}" if prio else policy
                             for name, (policy, prio) in policies.items()}
    summary["ros_domain_id"] = options.domain_id
    summary["cbf"] = not options.no_cbf
    summary["disturbance_compensation"] = not options.no_disturbance_compensation
    if failure:
        summary["failure"] = failure
    if salvaged:
        summary["bag_reindexed"] = salvaged
    if sup.aborted:
        summary["aborted"] = [child.name for child in sup.aborted]
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    if options.progress is not False and _isatty(sys.stderr):
        _print(file=sys.stderr)
    if not options.quiet:
        _print(format_table(summary))
    if failure:
        _print(f"orchestrate.py run: error: {failure}", file=sys.stderr)
        return EXIT_NODE_FAILED
    if interrupted:
        _print(f"orchestrate.py run: interrupted ({signal.Signals(stop.signum).name}); nodes "
               "stopped" + ((", bag reindexed" if salvaged else ", bag finalized") if options.bag
                            else ""), file=sys.stderr)
        return EXIT_INTERRUPTED
    return EXIT_OK


def salvage_bag(bag_dir: str, recorder_exit: int | None) -> str | None:
    """Make the bag whole when its recorder did not finish it; say so in one line, else None.

    A recorder that does not exit within its grace is SIGKILLed, and leaves its last chunk cut
    off and no summary or ``metadata.yaml``. It can miss that grace without any fault of its
    own: rclpy's take holds the GIL, so a DDS call that blocks (as one did for over 4 s after a
    node was SIGKILLed) keeps Python from running the SIGINT handler. What it had flushed is
    rebuilt from the disk, as ``ballbot bag reindex`` would, so the run's bag opens.
    """
    from ballbot_msgs_py.bag.reindex import reindex
    if recorder_exit == 0 and (Path(bag_dir) / "metadata.yaml").is_file():
        return None
    how = describe_exit(recorder_exit)
    try:
        result = reindex(bag_dir)
    except (BallbotError, OSError) as exc:
        return f"the recorder did not finish the bag ({how}), and it cannot be reindexed: {exc}"
    return (f"the recorder did not finish the bag ({how}); reindexed from disk: "
            f"{result.messages} message(s) kept" +
            (f", {len(result.dropped)} cut-off record(s) dropped" if result.dropped else ""))


def raise_chain(children, priority: int) -> None:
    """SCHED_FIFO ``priority`` for the control-chain processes among ``children``, with one
    warning line when the kernel refuses (the run goes on at the normal policy)."""
    if not all([scheduling.raise_to_fifo(c.popen.pid, chain_priority(c.name, priority))
                for c in _chain(children)]):
        _print(f"orchestrate.py run: warning: the control chain runs at the normal policy, not "
               f"SCHED_FIFO {priority} (needs root, CAP_SYS_NICE or an rtprio limit; "
               f"--realtime-priority 0 silences this)", file=sys.stderr)


def chain_priority(name: str, priority: int) -> int:
    """The SCHED_FIFO priority of control-chain process ``name`` under ``--realtime-priority``
    ``priority`` (at least 1)."""
    return max(1, priority - CONTROL_CHAIN[name.rsplit("/", 1)[-1]])


def chain_policies(children) -> dict:
    """``{child name: (policy, priority)}`` of the control-chain processes among ``children``,
    read from the kernel (a refused SCHED_FIFO request is silent in the child)."""
    return {c.name: scheduling.policy_of(c.popen.pid) for c in _chain(children)}


def _chain(children) -> list:
    """The control-chain processes among ``children`` (any robot's namespace)."""
    return [c for c in children if c.name.rsplit("/", 1)[-1] in CONTROL_CHAIN]


#: Wall seconds the last ground truth gets to reach the monitor once the sim has exited.
LAST_TRUTH_WAIT_S = 0.3


def _await_last_truth(monitor, duration: float | None) -> None:
    """Until the monitor holds the ground truth of t = ``duration`` (published before the sim
    exited, so it is on its way here), at most LAST_TRUTH_WAIT_S; None: the whole wait."""
    end = time.monotonic() + LAST_TRUTH_WAIT_S
    while time.monotonic() < end:
        if duration is not None and monitor.sim_time() >= duration - 1e-6:
            return
        time.sleep(0.01)


def _isatty(stream) -> bool:
    try:
        return stream.isatty()
    except (OSError, ValueError):
        return False


def _watch(monitor, sup, sim, stop, options, deadline, on_first_truth) -> str | None:
    """Until the simulator ends: progress line, failure detection, the start-up deadline until
    the first ground truth, then ``on_first_truth()`` once."""
    show = options.progress if options.progress is not None else _isatty(sys.stderr)
    last_print = 0.0
    started = False
    while stop.signum is None:
        if not started and monitor.first_truth_wall is not None:
            started = True
            on_first_truth()
        for child in sup.children:
            code = child.poll()
            if code is None:
                continue
            if child is sim and code == 0:
                return None
            return death_message(child)
        if monitor.first_truth_wall is None and deadline.expired():
            return (f"{deadline.describe()}: "
                    f"{missing_for_first_truth(monitor, monitor.scenario, bool(options.bag))}")
        now = time.monotonic()
        if show and now - last_print > 0.25:
            t_sim = monitor.sim_time()
            wall = now - (monitor.first_truth_wall or now)
            _print(f"\r  sim {t_sim:7.2f} s   wall {wall:7.2f} s   RTF "
                   f"{t_sim / wall if wall > 0 else 0:5.2f}", end="", file=sys.stderr)
            last_print = now
        time.sleep(0.02)
    return None
