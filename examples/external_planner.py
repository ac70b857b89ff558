#!/usr/bin/env python3
"""An external planner for the ballbot, as a plain rclpy script: the recipe for integrating one.

It talks to the controller only through the standard topics (see docs/ARCHITECTURE.md):

1. waits for sim time and the robot's estimated odometry (``ballbot/odom``, nav_msgs/Odometry);
2. sends an L-shaped nav_msgs/Path on ``ballbot/plan`` (default QoS: volatile, so it waits for
   the controller's subscription first). Its pose stamps are
   the sim times at which to be at each pose (``--untimed``: all zero, followed at the
   controller's nominal speed), and waits until the robot is within ``--tolerance`` of its end;
3. sends a geometry_msgs/PoseStamped goal on ``/goal_pose`` (``--goal-topic``) and waits until
   the robot is there and slow;
4. sends geometry_msgs/Twist on ``ballbot/cmd_vel`` at 10 Hz of sim time for ``--cmd-duration``
   s, then stops sending: the controller brakes its reference and holds; the script waits until
   the robot has stayed at rest (speed below ``--rest-speed``) for 1 s of sim time.

Each phase prints one line ``phase NAME t=SIM_TIME x=.. y=..`` on stdout. Exit code 0 when
every phase completed, 1 on a timeout, 130 on Ctrl-C.

Usage (the domain comes from ``ROS_DOMAIN_ID``)::

    python orchestrate.py run config/scenarios/external_reference.yaml &
    python examples/external_planner.py [--namespace robot1]
"""

from __future__ import annotations

import argparse
import math
import sys
import time

CMD_RATE_HZ = 10.0


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        description="Drive a ballbot from outside: an L-shaped Path, then a goal pose, then "
                    "cmd_vel, over the standard ROS 2 topics. ROS_DOMAIN_ID selects the domain.")
    parser.add_argument("--namespace", default="", help="robot namespace, e.g. robot1 (default none)")
    parser.add_argument("--goal-topic", default=None,
                        help="goal topic (default /goal_pose, or /NS/goal_pose with --namespace)")
    parser.add_argument("--leg", type=float, nargs=2, default=(1.2, 1.0), metavar=("DX", "DY"),
                        help="the L: DX along x, then DY along y [m] (default 1.2 1.0)")
    parser.add_argument("--speed", type=float, default=0.3, help="path speed for the stamps [m/s]")
    parser.add_argument("--untimed", action="store_true",
                        help="all-zero pose stamps: the controller follows at its nominal speed")
    parser.add_argument("--goal", type=float, nargs=2, default=None, metavar=("X", "Y"),
                        help="goal [m] (default: 0.8 m back along x from the end of the L)")
    parser.add_argument("--cmd-vel", type=float, nargs=2, default=(0.2, 0.0), metavar=("VX", "VY"),
                        help="body-frame velocity command [m/s] (default 0.2 0)")
    parser.add_argument("--cmd-duration", type=float, default=2.0, help="s of sim time (default 2)")
    parser.add_argument("--tolerance", type=float, default=0.1, help="arrival tolerance [m]")
    parser.add_argument("--rest-speed", type=float, default=0.03, help="'at rest' below [m/s]")
    parser.add_argument("--timeout", type=float, default=120.0, help="wall s per phase (default 120)")
    args = parser.parse_args(argv)
    if args.speed <= 0.0 or args.tolerance <= 0.0 or args.cmd_duration < 0.0:
        parser.error("--speed and --tolerance must be > 0, --cmd-duration >= 0")
    return args


def topic(namespace: str, name: str) -> str:
    """Absolute topic of ``name`` under ``namespace``."""
    ns = namespace.strip("/")
    return f"/{ns}/{name}" if ns else f"/{name}"


def l_path(start, leg, speed: float, t0: float):
    """Times [s] and points [m] of the L from ``start``: a pose every 0.1 m, reached at ``speed``."""
    (x0, y0), (dx, dy) = start, leg
    pts, times = [], []
    n1, n2 = max(1, round(abs(dx) / 0.1)), max(1, round(abs(dy) / 0.1))
    for i in range(n1 + 1):
        pts.append((x0 + dx * i / n1, y0))
    for j in range(1, n2 + 1):
        pts.append((x0 + dx, y0 + dy * j / n2))
    arc = 0.0
    for k, p in enumerate(pts):
        if k:
            arc += math.dist(p, pts[k - 1])
        times.append(t0 + arc / speed)
    return times, pts


class Planner:
    """The planner's node: publishers, odometry and clock state."""

    def __init__(self, args):
        from geometry_msgs.msg import PoseStamped, Twist
        from nav_msgs.msg import Odometry, Path
        from rclpy.node import Node
        from rclpy.parameter import Parameter

        self.args = args
        self.node = Node("external_planner", parameter_overrides=[
            Parameter("use_sim_time", Parameter.Type.BOOL, True)])
        ns = args.namespace
        goal_topic = args.goal_topic or ("/" + ns.strip("/") + "/goal_pose" if ns else "/goal_pose")
        # rclpy's default QoS everywhere (reliable, volatile, depth 10), as Nav2 and most
        # planners publish: the controller accepts it (docs/QOS.md)
        self.plan_pub = self.node.create_publisher(Path, topic(ns, "ballbot/plan"), 10)
        self.goal_pub = self.node.create_publisher(PoseStamped, goal_topic, 10)
        self.cmd_pub = self.node.create_publisher(Twist, topic(ns, "ballbot/cmd_vel"), 10)
        self.odom = None
        self.node.create_subscription(Odometry, topic(ns, "ballbot/odom"), self._on_odom, 10)
        self.Path, self.PoseStamped, self.Twist = Path, PoseStamped, Twist

    def _on_odom(self, msg) -> None:
        self.odom = msg

    def now(self) -> float:
        """Sim time [s]."""
        return self.node.get_clock().now().nanoseconds * 1e-9

    def position(self):
        p = self.odom.pose.pose.position
        return p.x, p.y

    def speed(self) -> float:
        # the twist is in base_link (nav_msgs/Odometry): its norm is the speed in any frame
        v = self.odom.twist.twist.linear
        return math.sqrt(v.x * v.x + v.y * v.y + v.z * v.z)

    def spin_until(self, condition, what: str) -> None:
        import rclpy
        deadline = time.monotonic() + self.args.timeout
        while not condition():
            if time.monotonic() > deadline:
                raise TimeoutError(f"timed out after {self.args.timeout:g} s waiting for {what}")
            rclpy.spin_once(self.node, timeout_sec=0.02)

    def report(self, phase: str) -> None:
        x, y = self.position()
        print(f"phase {phase} t={self.now():.3f} x={x:.4f} y={y:.4f}", flush=True)

    def _stamp(self, msg, t: float) -> None:
        ns = max(0, int(round(t * 1e9)))
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(ns, 1_000_000_000)

    def send_path(self, times, pts) -> None:
        path = self.Path()
        path.header.frame_id = "odom"
        self._stamp(path, self.now())
        for t, (x, y) in zip(times, pts):
            pose = self.PoseStamped()
            pose.header.frame_id = "odom"
            self._stamp(pose, 0.0 if self.args.untimed else t)
            pose.pose.position.x, pose.pose.position.y = float(x), float(y)
            pose.pose.orientation.w = 1.0
            path.poses.append(pose)
        # volatile: a message sent before the controller subscribes is lost, so wait for it
        self.spin_until(lambda: self.plan_pub.get_subscription_count() > 0,
                        "the controller's plan subscription")
        self.plan_pub.publish(path)

    def send_goal(self, x: float, y: float) -> None:
        goal = self.PoseStamped()
        goal.header.frame_id = "odom"
        self._stamp(goal, self.now())
        goal.pose.position.x, goal.pose.position.y = float(x), float(y)
        goal.pose.orientation.w = 1.0
        self.goal_pub.publish(goal)

    def near(self, target, after: float = 0.0, settled: bool = False):
        """Condition: within --tolerance of ``target`` at sim time >= ``after`` (and slow)."""
        tol, slow = self.args.tolerance, 2.0 * self.args.rest_speed
        return lambda: (self.now() >= after and math.dist(self.position(), target) <= tol
                        and (not settled or self.speed() < slow))

    def at_rest(self, duration: float = 1.0):
        """Condition: speed below --rest-speed for ``duration`` s of sim time without a break."""
        since = [None]

        def check() -> bool:
            if self.speed() >= self.args.rest_speed:
                since[0] = None
                return False
            since[0] = self.now() if since[0] is None else since[0]
            return self.now() - since[0] >= duration
        return check

    def run(self) -> None:
        a = self.args
        self.spin_until(lambda: self.odom is not None and self.now() > 0.0, "sim time and odometry")
        self.report("start")
        start = self.position()
        times, pts = l_path(start, a.leg, a.speed, self.now() + 0.5)
        self.send_path(times, pts)
        self.report("path_sent")
        self.spin_until(self.near(pts[-1], times[-1]), "the end of the path")
        self.report("path_done")
        goal = tuple(a.goal) if a.goal else (pts[-1][0] - 0.8, pts[-1][1])
        self.send_goal(*goal)
        self.report("goal_sent")
        self.spin_until(self.near(goal, settled=True), "the goal")
        self.report("goal_done")
        t_end = self.now() + a.cmd_duration
        next_t = self.now()
        self.report("cmd_vel_start")
        while self.now() < t_end:
            cmd = self.Twist()
            cmd.linear.x, cmd.linear.y = float(a.cmd_vel[0]), float(a.cmd_vel[1])
            self.cmd_pub.publish(cmd)
            next_t += 1.0 / CMD_RATE_HZ
            self.spin_until(lambda: self.now() >= min(next_t, t_end), "sim time")
        self.report("cmd_vel_stop")
        self.spin_until(self.at_rest(1.0), "rest")
        self.report("rest")


def main(argv=None) -> int:
    args = parse_args(argv)
    import rclpy
    rclpy.init()
    planner = Planner(args)
    try:
        planner.run()
        return 0
    except TimeoutError as exc:
        print(f"external_planner: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    finally:
        planner.node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    sys.exit(main())
