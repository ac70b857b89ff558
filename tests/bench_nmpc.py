"""NMPC solve-time benchmark: warm-started closed loops, each solver beside the IPOPT reference.

``run(quick)`` simulates the paper_static reference (0,0) -> (3,3) with the paper's two static
obstacles plus random extra obstacles (seed 0, none within 0.45 m of the path, so every scene is
feasible) for 2, 10, 40 and 200 obstacles in the scene, horizons 0.5 s and 1.0 s (the default
0.1 s step, the first interval one control period),
plant = the model's 1 ms RK4 with D(t) of eq. (26), controller on the true state every 20 ms.
Per configuration: solve time median / p95 / max over the steps (>= 200 unless quick; IPOPT,
at seconds per solve, only over the first 10 steps, so its tracking cost and clearance cover
0.2 s and are not comparable with the others'), the
closed loop's minimum clearance [m] and tracking cost sum dt |q - q_r|^2, fallbacks, and each
solver's median ratio to IPOPT on the same scene. Benchmarks measure; they never assert.
"""

from __future__ import annotations

import time

import numpy as np

from ballbot_control.nmpc.controller import Nmpc, NmpcConfig
from ballbot_sim.dynamics import BallbotModel
from tests import nmpc_closed_loop as cl

SOLVERS = {"sqp_rti/hpipm": dict(solver="sqp_rti", qp_solver="hpipm"),     # the default
           "sqp_rti/piqp": dict(solver="sqp_rti", qp_solver="piqp"),
           "sqp_rti/osqp": dict(solver="sqp_rti", qp_solver="osqp"),
           "ipopt": dict(solver="ipopt")}


def scene(count: int, seed: int = 0) -> list:
    """Obstacles (position, velocity, radius): the paper's two, then random ones off the path."""
    obs = [((1.0, 1.2), (0.0, 0.0), 0.3), ((2.0, 1.8), (0.0, 0.0), 0.3)]
    rng = np.random.default_rng(seed)
    while len(obs) < count:
        p = rng.uniform(-1.0, 4.0, size=2)
        r = rng.uniform(0.1, 0.3)
        dist_line = abs(p[0] - p[1]) / np.sqrt(2.0)
        if dist_line - r > 0.45:
            obs.append((tuple(p), (0.0, 0.0), r))
    return obs[:count]


def _tracking_cost(out, reference) -> float:
    """``sum dt |q - q_r|^2`` over the closed loop."""
    t = 0.02 * np.arange(out["x"].shape[0])
    ref = reference.sample(t)
    e = out["x"][:, :5] - ref[:, :5]
    return float(0.02 * np.sum(e * e))


def run(quick: bool = False) -> dict:
    model = BallbotModel()
    x0, ref, _, _ = cl.scenario("paper_static")
    steps = 60 if quick else 220
    ipopt_steps = 4 if quick else 10     # exact-Hessian IPOPT takes seconds per solve here
    counts = (2, 40) if quick else (2, 10, 40, 200)
    horizons = (0.5,) if quick else (0.5, 1.0)
    figures: dict = {}
    rows = []
    for horizon in horizons:
        controllers = {}
        for name, opts in SOLVERS.items():
            if quick and name == "sqp_rti/osqp":
                continue
            t0 = time.perf_counter()
            controllers[name] = (Nmpc(NmpcConfig(horizon=horizon, **opts), model),
                                 time.perf_counter() - t0)
        for count in counts:
            obstacles = scene(count)
            ipopt_median = None
            order = ["ipopt"] + [n for n in controllers if n != "ipopt"]   # reference first
            for name in order:
                ctrl, build = controllers[name]
                ctrl.reset()                                # cold start, same as a new run
                before = ctrl.fallback.count
                n_steps = ipopt_steps if name == "ipopt" else steps
                out = cl.run(ctrl, model, x0, ref, obstacles, n_steps * 0.02)
                st = out["solve_time"][1:] * 1e3          # the cold first step is not timed
                fig = {"median_ms": float(np.median(st)), "p95_ms": float(np.percentile(st, 95)),
                       "max_ms": float(np.max(st)), "steps": int(st.size),
                       "min_clearance_m": float(out["min_clearance"]),
                       "tracking_cost": _tracking_cost(out, ref),
                       "fallbacks": int(out["fallback_count"] - before), "build_s": build}
                if name == "ipopt":
                    ipopt_median = fig["median_ms"]
                fig["ipopt_ratio"] = ipopt_median / fig["median_ms"] if ipopt_median else None
                key = f"T{horizon:g}_obs{count}_{name}"
                figures[key] = fig
                rows.append((horizon, count, name, fig))
    print("| T [s] | obstacles | solver | median ms | p95 ms | max ms | steps | IPOPT/x "
          "| min clearance m | tracking cost | fallbacks |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for horizon, count, name, f in rows:
        ratio = f"{f['ipopt_ratio']:.1f}" if f["ipopt_ratio"] else "-"
        print(f"| {horizon:g} | {count} | {name} | {f['median_ms']:.2f} | {f['p95_ms']:.2f} | "
              f"{f['max_ms']:.2f} | {f['steps']} | {ratio} | {f['min_clearance_m']:.4f} | "
              f"{f['tracking_cost']:.4f} | {f['fallbacks']} |")
    print(f"\nIPOPT (exact Hessian, seconds per solve) is timed over {ipopt_steps - 1} steps after the "
          f"untimed cold one; its clearance and tracking cost cover those "
          f"{ipopt_steps * 0.02:g} s only. Others: {steps - 1} timed steps. IPOPT/x = IPOPT "
          "median / this median on the same scene; min clearance = min over the closed loop of "
          "the true distance to the nearest obstacle surface (h >= 0 <=> clearance >= 0).")
    return figures


if __name__ == "__main__":
    run(quick=False)
