"""Honest NMPC baselines and scaling, on the paper_static closed loop (in-process, no ROS).

Rows, each a warm-started closed loop from the same start on the same scene:

* ``sqp_rti/hpipm`` -- the controller as shipped: one Gauss-Newton SQP iteration per step.
* ``sqp_full/hpipm`` -- the same QP solver iterated to convergence every step (``|dw| < 1e-7``,
  at most 30 QPs): what the one-iteration RTI gives up in cost and clearance.
* ``ipopt_best`` -- IPOPT at its best: functions JIT-compiled to C, started from the shifted
  previous solution with its multipliers (IPOPT's warm-start options), with the better (lower
  median) of the exact and the limited-memory Hessian. The speed-up is quoted against it.
* ``ipopt_cold_exact`` -- IPOPT as a reference is usually run: exact Hessian, interpreted, cold.

Then the scaling figure: the step's median / p95 against the obstacles in the scene
(1, 4, 10, 40, 200) at N = 10, and against N (10, 20, 40) with the paper's two obstacles, with
the relevance filter's own cost timed separately (it is part of the step). Writes
``out/nmpc_scaling.png``. Benchmarks measure; they never assert.

Not part of the default ``make bench``: ``python -m tests.bench --only nmpc_baselines``.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from ballbot_control.nmpc import cbf
from ballbot_control.nmpc.controller import Nmpc, NmpcConfig
from ballbot_control.nmpc.solvers import IpoptSolver
from ballbot_sim.dynamics import BallbotModel
from tests import nmpc_closed_loop as cl
from tests.bench_nmpc import _tracking_cost, scene

CONTROL_PERIOD = 0.02


def _closed_loop(ctrl: Nmpc, model, x0, ref, obstacles, steps: int) -> dict:
    ctrl.reset()
    out = cl.run(ctrl, model, x0, ref, obstacles, steps * CONTROL_PERIOD)
    st = out["solve_time"][1:] * 1e3          # the cold first step is not timed
    return {"median_ms": float(np.median(st)), "p95_ms": float(np.percentile(st, 95)),
            "max_ms": float(np.max(st)), "steps": int(st.size),
            "min_clearance_m": float(out["min_clearance"]),
            "tracking_cost": _tracking_cost(out, ref),
            "peak_tilt_deg": out["peak_tilt_deg"]}


def _converged_sqp(config: NmpcConfig, model) -> Nmpc:
    """The shipped SQP, but every step iterates until the step ``dw`` is below 1e-7."""
    ctrl = Nmpc(config.replace(sqp_iterations=30, initial_sqp_iterations=30), model)
    solve = ctrl.solver.solve
    # the solver stops early on convergence only on a cold step; ask for that on every step
    ctrl.solver.solve = lambda w0, p, first: solve(w0, p, True)
    return ctrl


def _ipopt(config: NmpcConfig, model, hessian: str, jit: bool, warm: bool) -> Nmpc:
    ctrl = Nmpc(config.replace(solver="ipopt", ipopt_hessian=hessian), model)
    ctrl.solver = IpoptSolver(ctrl.problem, ctrl.config, jit=jit, warm_start=warm)
    return ctrl


def baselines(quick: bool) -> dict:
    model = BallbotModel()
    x0, ref, obstacles, duration = cl.scenario("paper_static")
    full = int(round(duration / CONTROL_PERIOD))
    steps = 60 if quick else full
    ipopt_steps = 20 if quick else 150
    cold_steps = 4 if quick else 10
    config = NmpcConfig()
    rows: dict = {}
    rows["sqp_rti/hpipm"] = _closed_loop(Nmpc(config, model), model, x0, ref, obstacles, steps)
    rows["sqp_full/hpipm"] = _closed_loop(_converged_sqp(config, model), model, x0, ref,
                                          obstacles, steps)
    best = None
    for hessian in ("exact", "limited-memory"):
        t0 = time.perf_counter()
        ctrl = _ipopt(config, model, hessian, jit=True, warm=True)
        build = time.perf_counter() - t0
        fig = _closed_loop(ctrl, model, x0, ref, obstacles, ipopt_steps)
        fig.update(hessian=hessian, build_s=build)
        rows[f"ipopt_jit_warm/{hessian}"] = fig
        if best is None or fig["median_ms"] < best["median_ms"]:
            best = fig
    rows["ipopt_best"] = dict(best)
    rows["ipopt_cold_exact"] = _closed_loop(_ipopt(config, model, "exact", jit=False, warm=False),
                                            model, x0, ref, obstacles, cold_steps)
    ours = rows["sqp_rti/hpipm"]["median_ms"]
    print("| solver | median ms | p95 ms | max ms | timed steps | min clearance m "
          "| tracking cost | peak tilt deg | median / ours |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name, f in rows.items():
        print(f"| {name} | {f['median_ms']:.2f} | {f['p95_ms']:.2f} | {f['max_ms']:.2f} | "
              f"{f['steps']} | {f['min_clearance_m']:.4f} | {f['tracking_cost']:.4f} | "
              f"{f['peak_tilt_deg']:.2f} | {f['median_ms'] / ours:.1f}x |")
    print(f"\nIPOPT at its best is the {best['hessian']} Hessian, JIT-compiled and warm-started: "
          f"{best['median_ms'] / ours:.0f}x the shipped step's median. The cold exact-Hessian "
          f"row ({rows['ipopt_cold_exact']['median_ms'] / ours:.0f}x) is the usual reference "
          "setting. IPOPT rows cover their first timed steps only (shorter loops: their cost "
          "and clearance are not comparable with the full-length rows).")
    return rows


def _relevance_cost(ctrl: Nmpc, obstacles, repeats: int = 200) -> float:
    """Median wall time [ms] of the relevance filter alone at the start state."""
    x0 = np.zeros(10)
    seen = [cl.ObstacleEstimate(i, np.asarray(o[0]), np.asarray(o[1]), o[2], 0)
            for i, o in enumerate(obstacles)]
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        ctrl._relevant(x0, seen, 0)
        times.append(time.perf_counter() - t0)
    return float(np.median(times) * 1e3)


def scaling(quick: bool, figure: Path) -> dict:
    model = BallbotModel()
    x0, ref, _, _ = cl.scenario("paper_static")
    steps = 40 if quick else 200
    counts = (1, 10) if quick else (1, 4, 10, 40, 200)
    stages = (10, 20) if quick else (10, 20, 40)
    out: dict = {"obstacles": {}, "stages": {}}
    ctrl = Nmpc(NmpcConfig(), model)
    for count in counts:
        obstacles = scene(max(count, 2))[:count]
        fig = _closed_loop(ctrl, model, x0, ref, obstacles, steps)
        fig["relevance_ms"] = _relevance_cost(ctrl, obstacles)
        out["obstacles"][count] = fig
    step = NmpcConfig().step
    for n in stages:
        config = NmpcConfig(horizon=round(step * n, 9))
        fig = _closed_loop(Nmpc(config, model), model, x0, ref, scene(2), steps)
        out["stages"][n] = fig
    print("\n| scene | median ms | p95 ms | relevance filter ms | min clearance m |")
    print("|---|---|---|---|---|")
    for count, f in out["obstacles"].items():
        print(f"| {count} obstacles, N = 10 | {f['median_ms']:.2f} | {f['p95_ms']:.2f} | "
              f"{f['relevance_ms']:.3f} | {f['min_clearance_m']:.4f} |")
    for n, f in out["stages"].items():
        print(f"| 2 obstacles, N = {n} | {f['median_ms']:.2f} | {f['p95_ms']:.2f} | - | "
              f"{f['min_clearance_m']:.4f} |")
    _plot(out, figure)
    print(f"\nwrote {figure}")
    return out


def _plot(out: dict, figure: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_obs, ax_n) = plt.subplots(1, 2, figsize=(9, 3.6), constrained_layout=True)
    counts = sorted(out["obstacles"])
    for key, label in (("median_ms", "step median"), ("p95_ms", "step p95"),
                       ("relevance_ms", "relevance filter")):
        ax_obs.plot(counts, [out["obstacles"][c][key] for c in counts], "o-", label=label)
    ax_obs.set(xscale="log", xlabel="obstacles in the scene", ylabel="wall time [ms]",
               title="N = 10")
    ax_obs.legend()
    stages = sorted(out["stages"])
    for key, label in (("median_ms", "step median"), ("p95_ms", "step p95")):
        ax_n.plot(stages, [out["stages"][n][key] for n in stages], "o-", label=label)
    ax_n.set(xlabel=f"shooting intervals N (step {NmpcConfig().step * 1e3:g} ms)",
             ylabel="wall time [ms]",
             title="2 obstacles")
    ax_n.legend()
    for ax in (ax_obs, ax_n):
        ax.grid(True, alpha=0.3)
        ax.set_ylim(bottom=0)
    figure.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(figure, dpi=110)
    plt.close(fig)


def run(quick: bool = False) -> dict:
    figures = {"baselines": baselines(quick)}
    print()
    figures["scaling"] = scaling(quick, Path("out") / "nmpc_scaling.png")
    return figures


if __name__ == "__main__":
    run(quick=False)
