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

from ballbot_msgs_py import topics
from ballbot_msgs_py.errors import BallbotError, ConfigError
from ballbot_msgs_py.orchestrator import scheduling
from ballbot_msgs_py.orchestrator.run_table import format_table
from ballbot_msgs_py.orchestrator.scheduling import DEFAULT_REALTIME_PRIORITY
from ballbot_msgs_py.params import read_yaml_file
from ballbot_msgs_py.orchestrator.domains import MAX_DOMAIN_ID, acquire_domain
from ballbot_msgs_py.orchestrator.startup import (DEFAULT_START_TIMEOUT_S, StartupDeadline,
                                                  missing_for_first_truth, wait_ready,
                                                  wait_recorder)
from ballbot_msgs_py.orchestrator.supervisor import Supervisor, death_message

from ballbot_msgs_py.resources import package_roots

EXIT_OK, EXIT_NODE_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130
NODE_NAMES = ("sim_node", "eso_node", "nmpc_node", "obstacles_node")
MODULES = {"sim_node": "ballbot_sim.sim_node", "eso_node": "ballbot_control.eso_node",
           "nmpc_node": "ballbot_control.nmpc_node",
           "obstacles_node": "ballbot_obstacles.obstacles_node"}
#: The controller's status period in a run [s]: each status logs every step since the last
#: (ballbot_msgs_py.step_log), and the steps after the last status of a run are not in the
#: summary, so shorter than the nodes' default of 1 s.
NMPC_DIAGNOSTICS_PERIOD = 0.2
#: Velocity factor on the other robots as obstacles (obstacles_node tracked_velocity_scale).
TRACKED_VELOCITY_SCALE = 0.5
DISCOVERY_RANGES = ("LOCALHOST", "SUBNET", "SYSTEM_DEFAULT", "OFF")


@dataclasses.dataclass(frozen=True)
class RunOptions:
    """Options of one run (the ``run`` subcommand's flags)."""

    scenario_path: str
    bag: str | None = None
    out: str | None = None
    realtime: bool = False
    no_cbf: bool = False
    no_disturbance_compensation: bool = False
    params: str | None = None
    domain_id: int | None = None
    duration: float | None = None
    discovery_range: str = "LOCALHOST"
    progress: bool | None = None      # None: only on a TTY
    quiet: bool = False
    foxglove: int | None = None       # port of the Foxglove bridge, None: no bridge
    start_timeout: float = DEFAULT_START_TIMEOUT_S   # wall s to the first ground truth + compiling
    #: SCHED_FIFO priority of the control chain in real time (0: the normal policy)
    realtime_priority: int = DEFAULT_REALTIME_PRIORITY


def check_params_file(path: str) -> None:
    """Refuse a ``--params`` file that does not exist or addresses no known node."""
    data = read_yaml_file(path)
    if data is None:
        return
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected 'node_name: ros__parameters:' mappings")
    for key in data:
        name = str(key).rstrip("/").rsplit("/", 1)[-1]
        if str(key) != "/**" and name not in NODE_NAMES and name != "**":
            raise ConfigError(f"{path}: {key}: unknown node (known: {', '.join(NODE_NAMES)})")


def node_argv(node: str, namespace: str, options: RunOptions, scenario_path: str,
              duration: float, others: tuple = (), scenario=None) -> list[str]:
    """Command line of one node: standard ROS arguments only (the node loads its installed
    defaults itself), then the user's ``--params`` file, the run's overrides, the namespace.

    ``others`` are the other robots' RobotSpecs: the obstacle node tracks their ``ballbot/odom``.
    """
    argv = [sys.executable, "-m", MODULES[node], "--ros-args"]
    if options.params:
        argv += ["--params-file", str(Path(options.params).resolve())]
    overrides: list[str] = []
    mode = "realtime" if options.realtime else "lockstep"
    if node == "sim_node":
        # the sim takes the plants, initial states and disturbance from the scenario itself
        overrides += [f"scenario_file:={scenario_path}", f"mode:={mode}",
                      f"duration:={float(duration)!r}"]
        # the monitor (and the recorder) must be matched before t = 0, or a bag or the
        # summary would start a few instants late, depending on the machine's load
        overrides.append(f"min_ground_truth_subscribers:={2 if options.bag else 1}")
        # the ESO as well as the recorder: matched by the recorder alone, a real-time run once
        # started before its ESO had matched the measurements and got no estimate for 0.39 s
        overrides.append(f"min_measurement_subscribers:={2 if options.bag else 1}")
        # /clock of t = 0 must reach the obstacle node (its own subscription and its time
        # source) and each controller's time source, or the controller waits 0.5 s for the
        # obstacles of t = 0 (seen); the recorder records /clock too
        robots = len(scenario.robot_specs)
        overrides.append(f"min_clock_subscribers:={3 * robots + (1 if options.bag else 0)}")
    elif node == "eso_node":
        # estimates (and odom) at the control rate: the controller uses no others, and each
        # extra estimate costs the whole chain (lockstep paper_moving RTF 1.37 at 100 Hz
        # estimates, 1.58 at 50 Hz, measured)
        overrides += [f"mode:={mode}", "estimate_rate:=50.0"]
    elif node == "obstacles_node":
        overrides += [f"scenario_file:={scenario_path}"]
        if others:
            odoms = [f"/{o.namespace.strip('/')}/{topics.ODOM}" for o in others]
            overrides += [f"tracked_odometry_topics:={json.dumps(odoms)}",
                          f"tracked_radii:={json.dumps([float(o.radius) for o in others])}",
                          # The other robot avoids this one too: predicting its full (evasive)
                          # velocity made both swerve ever harder (seen: 0.05 m apart, 2 m/s
                          # swerves); each robot takes half of the responsibility instead.
                          f"tracked_velocity_scale:={TRACKED_VELOCITY_SCALE!r}"]
    elif node == "nmpc_node":
        spec = next((s for s in scenario.robot_specs if s.namespace == namespace), None)
        overrides += [f"mode:={mode}", f"diagnostics_period:={NMPC_DIAGNOSTICS_PERIOD!r}"]
        if spec is not None:
            # The CBF keeps radius + this from each obstacle: the static ones and, in a
            # multi-robot run, the other robots (tracked with their own radius), so the sum.
            overrides.append(f"nmpc.robot_radius:={float(spec.radius)!r}")
        if namespace:
            # A namespaced robot listens to its own goal (/robot1/goal_pose), not the global one.
            overrides.append("reference.goal_topic:=goal_pose")
        if options.no_cbf:
            overrides.append("nmpc.use_cbf:=false")
        if options.no_disturbance_compensation:
            overrides.append("nmpc.use_disturbance_compensation:=false")
    for item in overrides:
        argv += ["-p", item]
    if namespace:
        argv += ["-r", f"__ns:=/{namespace.strip('/')}"]
    return argv


#: niceness of the recorder in a run (the nodes run at the orchestrator's own)
RECORDER_NICE = 10
#: the processes a real-time run schedules under SCHED_FIFO (orchestrator.scheduling), each
#: this much below --realtime-priority: short, periodic work above long work, as a driver sits
#: above its controller. Equal priorities do not preempt each other under SCHED_FIFO, so a
#: 2.5 ms solve would hold off the simulator's 5 ms tick on its core
CONTROL_CHAIN = {"sim_node": 0, "eso_node": 1, "obstacles_node": 2, "nmpc_node": 3}


#: niceness of the Foxglove bridge: a viewer must never take CPU from the control loop
BRIDGE_NICE = 10
#: the bridge's graph poll in a run [s]: the sim's topics appear only as sim time starts, and a
#: lockstep run of a few seconds is half over before a 1 s poll has advertised them (measured:
#: a viewer connected from the start got ground truth only from t = 2.1 s of 4)
BRIDGE_POLL_S = 0.2


def bridge_argv(port: int) -> list[str]:
    """The Foxglove bridge on ``port`` (loopback only; ``foxglove_bridge --host`` is wider)."""
    return [sys.executable, "-m", "ballbot_msgs_py.bridge.foxglove_bridge", "--port", str(port),
            "--poll-interval", str(BRIDGE_POLL_S)]


def recorder_argv(bag_dir: str) -> list[str]:
    """The recorder of the bag issue, recording every topic."""
    return [sys.executable, "-m", "ballbot_msgs_py.orchestrator.main", "record", "-o", bag_dir, "--all",
            "--poll-interval", "0.1"]


#: The domain of runs without --domain-id (the test suite sets it to the session's domain);
#: unset, each run gets a free one (ballbot_msgs_py.orchestrator.domains).
DOMAIN_ENV = "BALLBOT_DOMAIN_ID"


def default_domain(explicit: int | None) -> int | None:
    """``--domain-id``, else $BALLBOT_DOMAIN_ID, else None (choose a free domain)."""
    if explicit is not None:
        return explicit
    text = os.environ.get(DOMAIN_ENV, "").strip()
    if not text:
        return None
    if not text.isdigit():
        raise ConfigError(f"{DOMAIN_ENV}={text!r}: expected a domain id")
    return int(text)


def child_env(options: RunOptions) -> dict[str, str]:
    """Environment of every child (and of the orchestrator's own node)."""
    env = dict(os.environ)
    if options.domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(options.domain_id)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = options.discovery_range
    env.pop("ROS_LOCALHOST_ONLY", None)
    env["PYTHONUNBUFFERED"] = "1"
    env["PYTHONPATH"] = os.pathsep.join([*map(str, package_roots()), env.get("PYTHONPATH", "")])
    return env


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
               "stopped" + (", bag finalized" if options.bag else ""), file=sys.stderr)
        return EXIT_INTERRUPTED
    return EXIT_OK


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
