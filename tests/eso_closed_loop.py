"""In-process mirror of a lockstep graph run with the ESO in the loop (no ROS), for sweeps.

The plant (its own, possibly mismatched, :class:`ModelParams`) is integrated with RK4 at 1 ms,
measured every 5 ms (200 Hz); the ESO (nominal model) takes every measurement with the command in
force; the NMPC (nominal model) answers every 4th with ``x_hat`` and ``d_hat``, and its command
acts over the next 20 ms, as in lockstep (docs/ARCHITECTURE.md). It reproduces the graph's
figures: paper_moving at the box corner +20 % in mass, COM height and inertia gave the same
clearance, tilt and speed to the printed digits as ``orchestrate.py run`` (docs/SAFETY.md).

Usage::

    .venv/bin/python -m tests.eso_closed_loop paper_moving 0.2 0.2 0.2 [paper|none]
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import yaml

from ballbot_control.eso.observer import EsoConfig, ExtendedStateObserver
from ballbot_control.nmpc.controller import Nmpc, NmpcConfig, StateEstimate
from ballbot_msgs_py.obstacle_markers import ObstacleEstimate
from ballbot_msgs_py.scenario import load_scenario, scenario_from_mapping
from ballbot_sim.dynamics import BallbotModel, ModelParams
from ballbot_control.reference.pacing import PacingConfig, ReferencePacer
from ballbot_control.reference.trajectory import delayed, from_waypoints
from ballbot_sim.sim_core import SimConfig, make_integrators

SCENARIOS = Path(__file__).resolve().parent.parent / "config" / "scenarios"
MEASUREMENT_S = 0.005
PER_CONTROL = 4


def plant_params(mass: float, com: float, inertia: float) -> ModelParams:
    """The nominal model with m_a, l and J_a scaled by (1 + each) (fractions, e.g. 0.2)."""
    nominal = ModelParams()
    return nominal.replace(m_a=nominal.m_a * (1 + mass), l=nominal.l * (1 + com),
                           J_a=tuple(v * (1 + inertia) for v in nominal.J_a))


def run(name: str, mass=0.0, com=0.0, inertia=0.0, disturbance: str | None = None,
        config: NmpcConfig | None = None) -> dict:
    """One scenario file of config/scenarios; returns ground-truth figures (see the keys)."""
    sc = load_scenario(SCENARIOS / f"{name}.yaml")
    out = run_scenario(sc, plant_params(mass, com, inertia), config, disturbance)
    return dict(name=name, mass=mass, com=com, inertia=inertia, **out)


def run_scenario(sc, plant: ModelParams, config: NmpcConfig | None = None,
                 disturbance: str | None = None, on_step=None,
                 pacing: PacingConfig = PacingConfig()) -> dict:
    """One loaded :class:`~ballbot_msgs_py.scenario.Scenario` against ``plant``; ``on_step``,
    if given, is called with every control step's :class:`NmpcResult`. The reference is paced
    by ``pacing`` on the estimate, as the node's reference manager paces a timed path."""
    x0 = np.zeros(10)
    x0[:5] = sc.initial_state
    path = from_waypoints(sc.reference.waypoints, sc.reference.speed)
    pacer = ReferencePacer(pacing)
    obstacles = [(o.position, o.velocity, o.radius) for o in sc.obstacles]
    duration = sc.duration
    model = BallbotModel()
    step = make_integrators(SimConfig(model=plant, disturbance=disturbance or sc.disturbance))[0]
    controller = Nmpc((config or NmpcConfig()).replace(robot_radius=sc.robot_radius), model)
    controller.warm_up(keep=True)
    eso = ExtendedStateObserver(model, EsoConfig(sample_period=MEASUREMENT_S))
    pos = np.array([o[0] for o in obstacles], float).reshape(-1, 2)
    vel = np.array([o[1] for o in obstacles], float).reshape(-1, 2)
    rad = np.array([o[2] for o in obstacles], float).reshape(-1)
    x = np.array(x0, float)
    eso.update(x[:5], np.zeros(3))
    u = np.zeros(3)
    xs, ts = [x.copy()], [0.0]
    for i in range(int(round(duration / MEASUREMENT_S))):
        t = i * MEASUREMENT_S
        if i % PER_CONTROL == 0:
            t_ns = i * 5_000_000
            seen = [ObstacleEstimate(j, pos[j] + vel[j] * t, vel[j], rad[j], t_ns)
                    for j in range(pos.shape[0])]
            x_hat = eso.estimate.state
            path = delayed(path, pacer.advance(path, t, x_hat[:2]))
            res = controller.step(StateEstimate(t_ns, x_hat, eso.disturbance_estimate()),
                                  path, seen)
            u = np.clip(res.u, -10.0, 10.0)          # the plant's saturation (model.yaml)
            # as nmpc_node does once the command is out: the next step's QP, a period ahead
            controller.prepare(t_ns + PER_CONTROL * 5_000_000, path, seen)
            if on_step is not None:
                on_step(res)
        x = np.asarray(step(x, u, t)).ravel()
        xs.append(x.copy())
        ts.append(t + MEASUREMENT_S)
        if not np.all(np.isfinite(x)) or np.max(np.abs(x[2:4])) > 1.5:
            break                                     # fell over
        eso.update(x[:5], u)
    X, T = np.array(xs), np.array(ts)
    speed = np.hypot(X[:, 5], X[:, 6])
    clearance = np.inf
    if pos.shape[0]:
        c = pos[None] + vel[None] * T[:, None, None]
        gap = np.hypot(X[:, None, 0] - c[..., 0], X[:, None, 1] - c[..., 1])
        clearance = float((gap - rad[None] - sc.robot_radius).min())
    goal = np.asarray(sc.reference.waypoints[-1])
    return dict(disturbance=disturbance or sc.disturbance, t_end=round(float(T[-1]), 2),
                clearance=round(clearance, 4),
                tilt=round(float(np.degrees(np.hypot(X[:, 2], X[:, 3])).max()), 2),
                speed=round(float(speed.max()), 3),
                speed_last_2s=round(float(speed[T >= T[-1] - 2.0].max()), 3),
                final_error=round(float(np.hypot(*(X[-1, :2] - goal))), 3),
                fallbacks=controller.fallback.count,
                prepared=round(controller.preparation_counts["used"] / max(1, controller.steps), 3))


SWEPT_ROBOT = """name: obstacle_through_robot
duration: 4.0
robot_radius: 0.0
initial_state: [0.0, 0.0, 0.0, 0.0, 0.0]
reference:
  waypoints: [[0.0, 0.0], [0.001, 0.0]]
  speed: 0.001
disturbance: none
obstacles:
  - {position: [-3.0, 0.0], velocity: [3.0, 0.0], radius: 0.6}
"""


def swept_robot_run(config: NmpcConfig) -> dict:
    """The forced infeasibility: a 0.6 m obstacle swept at 3 m/s through the robot at rest.

    Returns the ground truth's ``tilt_deg`` (max), ``fell`` (the run ended early) and
    ``max_plan_rate``: the largest |phi_x_dot|, |phi_y_dot|, |psi_dot| [rad/s] over the nodes
    after the first of every plan the controller sent.
    """
    sc = scenario_from_mapping(yaml.safe_load(SWEPT_ROBOT))
    rates = []

    def record(res):
        if res.fallback == "none":
            rates.append(float(np.abs(np.asarray(res.states)[1:, 7:10]).max()))

    out = run_scenario(sc, ModelParams(), config, on_step=record)
    return dict(tilt_deg=out["tilt"], fell=out["t_end"] < sc.duration - 0.01,
                max_plan_rate=max(rates, default=0.0))


if __name__ == "__main__":
    args = sys.argv[1:]
    print(json.dumps(run(args[0], *(float(a) for a in args[1:4]),
                         disturbance=args[4] if len(args) > 4 else None)))
