"""In-process closed loop for the NMPC (no ROS): plant = the model's RK4 integrator with D(t).

Shared by tests/test_nmpc.py and tests/bench_nmpc.py. The controller sees the true state every
control period (20 ms); obstacles move at constant velocity as in the scenario files.
"""

from __future__ import annotations

import time

import numpy as np

from ballbot_control.nmpc.controller import Nmpc, NmpcConfig, StateEstimate
from ballbot_control.reference.trajectory import from_waypoints
from ballbot_msgs_py.obstacle_markers import ObstacleEstimate
from ballbot_msgs_py.codegen_cache import compiled
from ballbot_sim.dynamics import BallbotModel

CONTROL_NS = 20_000_000
_PLANTS: dict = {}


def plant(model: BallbotModel, disturbance: str):
    """Compiled ``F(x, u, t0)``: 20 RK4 steps of 1 ms (one control period)."""
    key = (id(model), disturbance)
    if key not in _PLANTS:
        _PLANTS[key] = compiled(model.integrator(0.001, 20, disturbance))
    return _PLANTS[key]


def run(controller: Nmpc, model: BallbotModel, x0, reference, obstacles, duration: float,
        disturbance: str = "paper", robot_radius: float = 0.0) -> dict:
    """Simulate ``duration`` s; obstacles as (position, velocity, radius) at t = 0.

    Returns arrays ``t``, ``x`` (K+1, 10), ``u`` (K, 3), the step's wall time ``solve_time``
    (K,) [s] and its CPU time ``cpu_time`` (K,) [s] (this thread's: what the step cost, however
    loaded a shared machine is), the clearance ``min_h`` (true positions vs true obstacles, every
    control instant) and the fallback count.
    """
    f = plant(model, disturbance)
    x = np.asarray(x0, dtype=float)
    steps = int(round(duration / 0.02))
    xs, us, times, cpu, hs = [x], [], [], [], []
    obs_pos = np.array([o[0] for o in obstacles], dtype=float).reshape(-1, 2)
    obs_vel = np.array([o[1] for o in obstacles], dtype=float).reshape(-1, 2)
    obs_rad = np.array([o[2] for o in obstacles], dtype=float).reshape(-1)
    fallback = 0
    for k in range(steps):
        t_ns = k * CONTROL_NS
        t = t_ns * 1e-9
        seen = [ObstacleEstimate(i, obs_pos[i] + obs_vel[i] * t, obs_vel[i], obs_rad[i], t_ns)
                for i in range(obs_pos.shape[0])]
        t0, c0 = time.perf_counter(), time.thread_time()
        res = controller.step(StateEstimate(t_ns, x), reference, seen)
        cpu.append(time.thread_time() - c0)
        times.append(time.perf_counter() - t0)
        fallback = res.fallback_count
        if obs_pos.shape[0]:
            c = obs_pos + obs_vel * t
            d = np.hypot(c[:, 0] - x[0], c[:, 1] - x[1]) - obs_rad - robot_radius
            hs.append(float(np.min(d)))
        x = np.asarray(f(x, res.u, t)).ravel()
        xs.append(x)
        us.append(res.u)
    x_arr = np.array(xs)
    return {"x": x_arr, "u": np.array(us), "solve_time": np.array(times),
            "cpu_time": np.array(cpu),
            "min_clearance": min(hs) if hs else np.inf,
            "peak_tilt_deg": float(np.degrees(np.max(np.abs(x_arr[:, 2:4])))),
            "final_error": float(np.hypot(x_arr[-1, 0] - 3.0, x_arr[-1, 1] - 3.0)),
            "fallback_count": fallback}


def scenario(name: str):
    """(x0, reference, obstacles, duration) of a paper scenario file."""
    from pathlib import Path

    from ballbot_msgs_py.scenario import load_scenario
    sc = load_scenario(Path(__file__).resolve().parent.parent / "config" / "scenarios"
                       / f"{name}.yaml")
    x0 = np.zeros(10)
    x0[:5] = sc.initial_state
    ref = from_waypoints(sc.reference.waypoints, sc.reference.speed)
    obs = [(o.position, o.velocity, o.radius) for o in sc.obstacles]
    return x0, ref, obs, sc.duration


def paper(name: str, config: NmpcConfig | None = None, model: BallbotModel | None = None):
    """Run a paper scenario in-process; returns :func:`run`'s dict."""
    model = model or BallbotModel()
    x0, ref, obs, duration = scenario(name)
    return run(Nmpc(config or NmpcConfig(), model), model, x0, ref, obs, duration)
