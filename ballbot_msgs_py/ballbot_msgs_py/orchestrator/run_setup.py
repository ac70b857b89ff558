"""What one ``orchestrate.py run`` starts: its options, and each process's command line and
environment.

Pure (no rclpy): :class:`RunOptions` (the ``run`` subcommand's flags), the check of a
``--params`` file, and the command lines of the nodes, the recorder and the Foxglove bridge,
with the overrides a run passes to each node and why.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
from pathlib import Path

from ballbot_msgs_py import topics
from ballbot_msgs_py.errors import ConfigError
from ballbot_msgs_py.orchestrator.scheduling import DEFAULT_REALTIME_PRIORITY
from ballbot_msgs_py.orchestrator.startup import DEFAULT_START_TIMEOUT_S
from ballbot_msgs_py.params import read_yaml_file
from ballbot_msgs_py.resources import package_roots

__all__ = ["NODE_NAMES", "MODULES", "NMPC_DIAGNOSTICS_PERIOD", "TRACKED_VELOCITY_SCALE",
           "DISCOVERY_RANGES", "RunOptions", "check_params_file", "node_argv", "BRIDGE_POLL_S",
           "bridge_argv", "recorder_argv", "DOMAIN_ENV", "default_domain", "child_env"]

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
        if options.realtime:
            # the wall clock starts once every controller has answered t = 0: a chain silent
            # for 0.7 s after the start once left the plant unactuated and the robot fell
            overrides.append(f"first_command_timeout:={FIRST_COMMAND_TIMEOUT_S!r}")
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


#: the bridge's graph poll in a run [s]: the sim's topics appear only as sim time starts, and a
#: lockstep run of a few seconds is half over before a 1 s poll has advertised them (measured:
#: a viewer connected from the start got ground truth only from t = 2.1 s of 4)
BRIDGE_POLL_S = 0.2


def bridge_argv(port: int) -> list[str]:
    """The Foxglove bridge on ``port`` (loopback only; ``foxglove_bridge --host`` is wider)."""
    return [sys.executable, "-m", "ballbot_msgs_py.bridge.foxglove_bridge", "--port", str(port),
            "--poll-interval", str(BRIDGE_POLL_S)]


#: Wall seconds a real-time run's sim holds t = 0 for every controller's first command.
FIRST_COMMAND_TIMEOUT_S = 10.0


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
