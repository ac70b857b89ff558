"""Fault suite, bad messages: an independent rclpy process injects them.

The graph is real: sim_node, eso_node and obstacles_node run as separate processes in lockstep.
This test process is (a) the controller -- a discrete LQR on the ESO estimate, answering every
control instant -- and (b) the attacker: it publishes malformed messages on the graph's topics
(NaN/inf, wrong array sizes, wrong joint names, stamps far in the past and the future, a /clock
jumping around) while the loop runs. Checked against independent truths:

* every node is still running and the sim finishes its duration;
* the ground truth (``ballbot/ground_truth/state``) is finite, upright, and its applied torques are
  finite and within the limit: nothing non-finite reached the plant;
* the drop counters in each node's /diagnostics equal the number of bad messages injected;
* each node warned on stderr, rate-limited (far fewer warning lines than bad messages).

The second test does the same against nmpc_node (bad estimates, obstacles, Paths) and needs it.
The counts are printed as one table row per fault for docs/RELIABILITY.md.
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path
from rclpy.executors import SingleThreadedExecutor
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from visualization_msgs.msg import MarkerArray

from ballbot_msgs_py import conversions as cv
from ballbot_msgs_py import topics
from ballbot_msgs_py.obstacle_markers import ObstacleEstimate, encode
from ballbot_msgs_py.qos import CLOCK, DIAGNOSTICS, LATCHED, STREAM
from ballbot_sim.dynamics import BallbotModel
from tests.ros_harness import CONFIG, NodeProcess, wait_until

pytestmark = [pytest.mark.faults, pytest.mark.ros]
NS = 1_000_000_000
CTRL_NS = 20_000_000
DURATION = 8.0
INJECT_FROM, INJECT_TO = 1.5, 7.0           # s of sim time (the graph runs at RTF ~2: a long window)
SCENARIO = CONFIG / "scenarios" / "paper_static.yaml"
ROS = ["--ros-args"]   # every node loads its installed defaults (config/*.yaml) itself
# the sim starts once the probe's ground-truth subscription has matched: the probe's truth is
# the test's evidence, and at a lockstep RTF of 4-6 a match 1.6 wall s late missed the whole
# 8 s run (a fresh-clone CI: no truth sample at all)
PROBE_MATCHED = ["-p", "min_ground_truth_subscribers:=1"]


def _js(stamp_ns: int, names, position=(), velocity=(), effort=()) -> JointState:
    msg = JointState()
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(stamp_ns), NS)
    msg.name = list(names)
    msg.position = [float(v) for v in position]
    msg.velocity = [float(v) for v in velocity]
    msg.effort = [float(v) for v in effort]
    return msg


def bad_torque_commands(t_ns: int) -> list[tuple[str, JointState]]:
    """Malformed wheel_torque_cmd messages relative to sim time ``t_ns`` (stamp on the grid)."""
    w = topics.WHEEL_NAMES
    k = (t_ns // CTRL_NS) * CTRL_NS
    return [("torque NaN", _js(k, w, effort=[math.nan, 0.0, 0.0])),
            ("torque +inf", _js(k, w, effort=[0.0, math.inf, 0.0])),
            ("torque -inf", _js(k, w, effort=[0.0, 0.0, -math.inf])),
            ("torque wrong size", _js(k, w[:2], effort=[1.0, 1.0])),
            ("torque 4 values", _js(k, (*w, "wheel_4"), effort=[1.0] * 4)),
            ("torque wrong names", _js(k, ("a", "b", "c"), effort=[1.0] * 3)),
            ("torque stamp +1000 s", _js(k + 1000 * NS, w, effort=[5.0, 5.0, 5.0])),
            ("torque stamp 0 (far past)", _js(0, w, effort=[5.0, 5.0, 5.0]))]


def bad_measurements(t_ns: int) -> list[tuple[str, JointState]]:
    c = topics.COORDINATE_NAMES
    return [("measurement NaN", _js(t_ns, c, position=[0.0, math.nan, 0.0, 0.0, 0.0])),
            ("measurement inf", _js(t_ns, c, position=[math.inf, 0.0, 0.0, 0.0, 0.0])),
            ("measurement wrong size", _js(t_ns, c[:3], position=[0.0] * 3)),
            ("measurement wrong names", _js(t_ns, ("q0", "q1", "q2", "q3", "q4"),
                                            position=[0.0] * 5)),
            ("measurement stamp +1000 s", _js(t_ns + 1000 * NS, c, position=[0.5] * 5)),
            ("measurement stamp 0 (far past)", _js(0, c, position=[0.5] * 5))]


class Probe:
    """The controller and attacker: an rclpy node spun in a background thread."""

    def __init__(self, name: str, attacker: bool = True):
        self.node = rclpy.create_node(name)
        self.lock = threading.Lock()
        self.truth: list[tuple[int, np.ndarray, np.ndarray]] = []
        self.applied: list[np.ndarray] = []   # joint_states effort: applied torques
        self.estimates: list[tuple[int, np.ndarray]] = []
        self.diags: list[tuple[str, dict[str, str]]] = []
        self.markers: list[int] = []
        n = self.node
        n.create_subscription(JointState, topics.GROUND_TRUTH_STATE, self._on_truth, STREAM)
        n.create_subscription(JointState, topics.JOINT_STATES, self._on_wheels, STREAM)
        n.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, self._on_diag, DIAGNOSTICS)
        n.create_subscription(MarkerArray, topics.OBSTACLES, self._on_markers, 10)
        if attacker:  # (a command publisher would let the sim start before the controller)
            self.cmd_pub = n.create_publisher(JointState, topics.WHEEL_TORQUE_CMD, STREAM)
            self.meas_pub = n.create_publisher(JointState, topics.MEASUREMENT, STREAM)
            self.est_pub = n.create_publisher(JointState, topics.ESTIMATE, STREAM)
            self.clock_pub = n.create_publisher(Clock, topics.CLOCK, CLOCK)
            self.obst_pub = n.create_publisher(MarkerArray, topics.OBSTACLES, 10)
        self.plan_pub = n.create_publisher(Path, topics.PLAN, LATCHED)
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(n)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def _on_truth(self, msg: JointState) -> None:
        stamp = msg.header.stamp.sec * NS + msg.header.stamp.nanosec
        with self.lock:
            self.truth.append((stamp, np.array(msg.position), np.array(msg.velocity)))

    def _on_wheels(self, msg: JointState) -> None:
        with self.lock:       # the applied wheel torques
            self.applied.append(np.array(msg.effort))

    def _on_diag(self, msg: DiagnosticArray) -> None:
        with self.lock:
            for st in msg.status:
                self.diags.append((st.name, {kv.key: kv.value for kv in st.values}))

    def _on_markers(self, msg: MarkerArray) -> None:
        if msg.markers:
            s = msg.markers[0].header.stamp
            with self.lock:
                self.markers.append(s.sec * NS + s.nanosec)

    def sim_time_ns(self) -> int:
        with self.lock:
            return self.truth[-1][0] if self.truth else 0

    def last_diag(self, name_part: str) -> dict[str, str] | None:
        with self.lock:
            for name, values in reversed(self.diags):
                if name_part in name:
                    return values
        return None

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        self.thread.join(timeout=2.0)
        self.node.destroy_node()


@pytest.fixture
def probe():
    rclpy.init()
    made: list[Probe] = []

    def make(name: str, attacker: bool = True) -> Probe:
        made.append(Probe(name, attacker))
        return made[-1]
    yield make
    for p in made:
        p.close()
    rclpy.try_shutdown()


def attach_lqr(p: Probe) -> None:
    """u = -K x_hat on every estimate on the control grid (a resend gets the same answer)."""
    from tests.bench_eso import discrete_lqr
    gain = discrete_lqr(BallbotModel())
    answered: dict[int, np.ndarray] = {}

    def on_estimate(msg: JointState) -> None:
        try:
            stamp, q, qd, _ = cv.parse_state(msg, effort_size=5)
        except ValueError:
            return
        with p.lock:
            p.estimates.append((stamp, q))
        if stamp % CTRL_NS:
            return
        if stamp not in answered:
            answered[stamp] = -gain @ np.concatenate([q, qd])
        p.cmd_pub.publish(cv.torque_cmd_msg(stamp, answered[stamp]))

    p.node.create_subscription(JointState, topics.ESTIMATE, on_estimate, STREAM)


def check_truth(p: Probe, end_ns: int, torque_limit: float = 10.0) -> dict:
    with p.lock:
        truth = list(p.truth)
        eff = np.array(p.applied)
    assert truth and truth[-1][0] >= end_ns, "the sim did not reach the end of its duration"
    pos = np.array([t[1] for t in truth])
    vel = np.array([t[2] for t in truth])
    assert len(eff) > 0.9 * len(truth)
    assert np.isfinite(pos).all() and np.isfinite(vel).all() and np.isfinite(eff).all()
    assert np.abs(eff).max() <= torque_limit + 1e-12
    tilt = np.degrees(np.abs(pos[:, 2:4]).max())
    assert tilt < 20.0, f"tilted {tilt:.1f} deg"
    return {"samples": len(truth), "non_finite": 0, "max_tilt_deg": float(tilt)}


def warning_lines(proc: NodeProcess, word: str = "dropped") -> int:
    return sum(1 for ln in proc.logs().splitlines() if "WARN" in ln and word in ln)


def inject_during(p: Probe, makers, start_s: float, end_s: float, pause: float = 0.01) -> dict:
    """While sim time is in [start_s, end_s), publish one bad message every ``pause`` wall s,
    cycling through the kinds; return the count of each kind.

    One at a time on purpose: a flood faster than a node drains its reader queue (KEEP_LAST,
    depth 100) evicts *good* messages too, and a lost command stalls the lockstep loop (see
    docs/RELIABILITY.md, "limits").
    """
    counts: dict[str, int] = {}
    deadline = time.monotonic() + 60.0
    while p.sim_time_ns() < start_s * NS and time.monotonic() < deadline:
        time.sleep(0.01)
    i = 0
    while p.sim_time_ns() < end_s * NS and time.monotonic() < deadline:
        t_ns = p.sim_time_ns()
        batch = [(publish, kind, msg) for publish, make in makers for kind, msg in make(t_ns)]
        publish, kind, msg = batch[i % len(batch)]
        publish(msg)
        counts[kind] = counts.get(kind, 0) + 1
        i += 1
        time.sleep(pause)
    return counts


def _table(rows: list[tuple[str, int, int, str]]) -> str:
    lines = ["| fault | injected | dropped | reaching the plant | outcome |", "|---|---|---|---|---|"]
    lines += [f"| {a} | {b} | {c} | 0 non-finite | {d} |" for a, b, c, d in rows]
    return "\n".join(lines)


def test_plant_and_observer_drop_bad_messages_and_stay_upright(probe, node_processes, tmp_path):
    p = probe("fault_injector")
    attach_lqr(p)
    eso = NodeProcess("ballbot_control.eso_node", ROS, tmp_path)
    obst = NodeProcess("ballbot_obstacles.obstacles_node",
                       ROS + ["-p", f"scenario_file:={SCENARIO}"], tmp_path)
    sim = NodeProcess("ballbot_sim.sim_node", ROS + PROBE_MATCHED + [
        "-p", f"duration:={DURATION}", "-p", "disturbance:=none",
        "-p", "initial_state:=[0.0, 0.0, 0.02, -0.02, 0.0]"], tmp_path)
    node_processes += [eso, obst, sim]

    def bad_clocks(t_ns):
        return [("/clock +1000 s", Clock(clock=cv.ns_to_stamp(t_ns + 1000 * NS)))]

    counts = inject_during(p, [(p.cmd_pub.publish, bad_torque_commands),
                               (p.meas_pub.publish, bad_measurements)],
                           INJECT_FROM, INJECT_TO, pause=0.01)
    clock_counts = inject_during(p, [(p.clock_pub.publish, bad_clocks)], INJECT_TO, INJECT_TO + 0.2,
                                 pause=0.05)
    end_ns = int(DURATION * NS)
    deadline = time.monotonic() + 120.0
    while sim.alive() and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.5)
    assert sim.popen.returncode == 0, sim.logs()
    assert eso.alive(), eso.logs()
    assert obst.alive(), obst.logs()
    truth = check_truth(p, end_ns)

    n_cmd = sum(v for k, v in counts.items() if k.startswith("torque"))
    n_meas = sum(v for k, v in counts.items() if k.startswith("measurement"))
    assert len(counts) == 14 and min(counts.values()) >= 3, counts
    sim_diag = p.last_diag("sim_node")
    assert sim_diag is not None and sim_diag["state"] == "finished", sim_diag
    assert int(sim_diag["dropped_commands"]) == n_cmd, (sim_diag, counts)
    ok = wait_for_diag(p, "eso_node", end_ns)
    assert int(ok["dropped_commands"]) == n_cmd, (ok, counts)
    assert int(ok["dropped_measurements"]) == n_meas, (ok, counts)
    # the estimate was not disturbed: it matches the ground truth at every common stamp
    with p.lock:
        est = dict(p.estimates)
        truth_q = {t[0]: t[1] for t in p.truth}
    common = sorted(set(est) & set(truth_q))
    assert len(common) > 100
    err = max(np.degrees(np.abs(est[s][2:4] - truth_q[s][2:4]).max()) for s in common)
    assert err < 0.5, f"estimate off by {err:.2f} deg"
    # rate-limited warnings, and they were logged at all
    for proc, n in ((sim, n_cmd), (eso, n_cmd + n_meas)):
        lines = warning_lines(proc)
        assert 0 < lines < n / 2, (proc.name, lines, n)
    # the obstacle node, thrown into the future by the bad clocks, came back onto the grid
    with p.lock:
        markers = list(p.markers)
    assert markers and markers[-1] % CTRL_NS == 0 and end_ns - 0.1 * NS <= markers[-1] <= end_ns
    rows = [("wheel_torque_cmd: NaN/inf, wrong sizes/names, stamps +1000 s and 0 -> sim_node",
             n_cmd, int(sim_diag["dropped_commands"]), f"upright, max tilt {truth['max_tilt_deg']:.2f} deg"),
            ("wheel_torque_cmd (same) -> eso_node", n_cmd, int(ok["dropped_commands"]),
             f"estimate within {err:.3f} deg of the truth"),
            ("measurement: NaN/inf, wrong sizes/names, stamps +1000 s and 0 -> eso_node", n_meas,
             int(ok["dropped_measurements"]), f"estimate within {err:.3f} deg of the truth"),
            ("/clock jumping 1000 s ahead -> obstacles_node", sum(clock_counts.values()), 0,
             "resets, back on the sim-time grid")]
    print("\n" + _table(rows))


def wait_for_diag(p: Probe, name: str, end_ns: int, timeout: float = 10.0) -> dict[str, str]:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        d = p.last_diag(name)
        if d is not None and int(d.get("last_stamp_ns", "0")) >= end_ns:
            return d
        time.sleep(0.05)
    d = p.last_diag(name)
    assert d is not None, f"no diagnostics from {name}"
    return d


# --- the controller: bad estimates, obstacles and Paths (needs ballbot_control.nmpc_node) -------

def bad_estimates(t_ns: int) -> list[tuple[str, JointState]]:
    c = topics.COORDINATE_NAMES
    k = (t_ns // CTRL_NS) * CTRL_NS
    z = [0.0] * 5
    return [("estimate NaN", _js(k, c, [math.nan] + z[1:], z, z)),
            ("estimate inf velocity", _js(k, c, z, [math.inf] + z[1:], z)),
            ("estimate wrong size", _js(k, c[:4], z[:4], z[:4], z[:4])),
            ("estimate stamp +1000 s", _js(k + 1000 * NS, c, z, z, z)),
            ("estimate stamp 0 (far past)", _js(0, c, [0.3] * 5, z, z))]


def bad_obstacles(t_ns: int) -> list[tuple[str, MarkerArray]]:
    k = (t_ns // CTRL_NS) * CTRL_NS

    def one(pos, vel, radius, stamp):
        msg = encode([ObstacleEstimate(900, np.array([1.0, 1.0]), np.zeros(2), 0.3, stamp)],
                     stamp)
        for m in msg.markers:
            if m.ns == "obstacles":
                m.pose.position.x, m.pose.position.y = pos
                m.scale.x = m.scale.y = 2.0 * radius
        return msg
    return [("obstacle NaN position", one((math.nan, 0.0), None, 0.3, k)),
            ("obstacle inf position", one((math.inf, 0.0), None, 0.3, k)),
            ("obstacle negative radius", one((0.5, 0.5), None, -0.3, k)),
            ("obstacle stamp +1000 s", one((0.1, 0.1), None, 0.3, k + 1000 * NS))]


def bad_paths(t_ns: int) -> list[tuple[str, Path]]:
    def path(points):
        msg = Path()
        msg.header.frame_id = topics.ODOM_FRAME
        for i, (x, y) in enumerate(points):
            ps = PoseStamped()
            ps.header.frame_id = topics.ODOM_FRAME
            ps.header.stamp = cv.ns_to_stamp(t_ns + i * NS)
            ps.pose.position.x, ps.pose.position.y = x, y
            ps.pose.orientation.w = 1.0
            msg.poses.append(ps)
        return msg
    return [("plan NaN pose", path([(0.0, 0.0), (math.nan, 1.0)])),
            ("plan inf pose", path([(0.0, 0.0), (1.0, math.inf)]))]


@pytest.mark.slow
def test_controller_drops_bad_estimates_obstacles_and_paths(probe, node_processes, tmp_path):
    """With nmpc_node in the loop: bad estimates, obstacles and Paths are dropped by the
    controller, which never forwards them: the sim sees no bad command at all."""
    import importlib.util
    assert importlib.util.find_spec("ballbot_control.nmpc_node") is not None, \
        "ballbot_control.nmpc_node is missing (the fault suite needs it in the loop)"
    p = probe("fault_injector_nmpc")
    nmpc = NodeProcess("ballbot_control.nmpc_node", ROS, tmp_path)
    eso = NodeProcess("ballbot_control.eso_node", ROS, tmp_path)
    obst = NodeProcess("ballbot_obstacles.obstacles_node",
                       ROS + ["-p", f"scenario_file:={SCENARIO}"], tmp_path)
    node_processes += [nmpc, eso, obst]
    # the scenario's plan, as the orchestrator publishes it
    from ballbot_msgs_py.orchestrator.run_monitor import plan_samples
    from ballbot_msgs_py.scenario import load_scenario
    times, pts = plan_samples(load_scenario(SCENARIO).robot_specs[0].reference)
    # the controller's plan subscription is volatile (default QoS): publish once it matched
    assert wait_until(lambda: p.plan_pub.get_subscription_count() > 0, 60), nmpc.logs()[-2000:]
    p.plan_pub.publish(cv.path_msg([int(round(t * NS)) for t in times], pts))
    sim = NodeProcess("ballbot_sim.sim_node", ROS + PROBE_MATCHED + ["-p", f"duration:={DURATION}"],
                      tmp_path)
    node_processes.append(sim)
    counts = inject_during(p, [(p.est_pub.publish, bad_estimates),
                               (p.obst_pub.publish, bad_obstacles)], INJECT_FROM, INJECT_TO,
                           pause=0.02)
    path_counts = inject_during(p, [(p.plan_pub.publish, bad_paths)], INJECT_TO, INJECT_TO + 0.3,
                                pause=0.05)
    deadline = time.monotonic() + 180.0
    while sim.alive() and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.5)
    assert sim.popen.returncode == 0, sim.logs() + nmpc.logs()
    assert nmpc.alive(), nmpc.logs()
    truth = check_truth(p, int(DURATION * NS))
    sim_diag = p.last_diag("sim_node")
    # nothing the controller sent was refused by the plant: it forwarded none of the bad input
    assert int(sim_diag["dropped_commands"]) == 0, sim_diag
    assert warning_lines(nmpc) > 0 or warning_lines(nmpc, "reject") > 0, nmpc.logs()
    n = sum(counts.values()) + sum(path_counts.values())
    print(f"\ncontroller faults: {counts} {path_counts}; {n} injected, 0 commands refused by the "
          f"plant, max tilt {truth['max_tilt_deg']:.2f} deg; nmpc diagnostics "
          f"{p.last_diag('nmpc')}")
