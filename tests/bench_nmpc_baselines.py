"""Honest NMPC baselines and scaling, on the paper_static closed loop (in-process, no ROS).

Rows, each a warm-started closed loop from the same start on the same scene, timed in CPU time
of the step (``time.thread_time``: the shared machine's load does not enter):

* ``sqp_rti/hpipm`` -- the controller as shipped: one Gauss-Newton SQP iteration per step.
* ``sqp_full/hpipm`` -- the same QP solver iterated to convergence every step (``|dw| < 1e-7``,
  at most 30 QPs): what the one-iteration RTI gives up in cost and clearance.
* ``ipopt_compiled_warm/<hessian>`` -- IPOPT on the same NLP compiled to C once and cached
  (:mod:`tests.ipopt_nlp`), started from the shifted previous solution with its multipliers
  (IPOPT's warm-start options), with the exact and with the limited-memory Hessian;
  ``ipopt_best`` is the one with the lower median, and the speed-up is quoted against it.
* ``ipopt_cold_exact`` -- IPOPT as a reference is usually run (the package's ``IpoptSolver``):
  exact Hessian, ``expand=True`` in CasADi's virtual machine, no multiplier warm start. Seconds
  per step, so it runs the first ``COLD_STEPS`` steps only, and the shipped controller's cost
  and clearance over the same steps are printed beside it.

Then the scaling figure: the step's median / p95 against the obstacles in the scene
(1, 4, 10, 40, 200) at N = 10, and against N (10, 20, 40; 0.1 s steps) with the paper's two
obstacles, each row two closed loops pooled, with the CPU time per step of the parts that grow
with the scene beside it: the obstacle estimates' conversion to arrays, the relevance filter
and the reference governor (all part of the step). Writes
``out/nmpc_scaling.png``. Benchmarks measure; they never assert.

Not part of the default ``make bench``: ``python -m tests.bench --only nmpc_baselines``
(``--quick``: shorter loops, fewer rows).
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
from tests.bench_nmpc import scene
from tests.ipopt_nlp import CompiledIpopt

CONTROL_PERIOD = 0.02
#: steps of the cold, interpreted IPOPT row (seconds per step)
COLD_STEPS = 50
#: closed loops per scaling row, pooled
SCALING_REPEATS = 2


def _cpu_timed(obj, name: str, record: list):
    """Replace the method ``obj.name`` by one that appends ``(CPU time [s], result)`` of each
    call to ``record``; returns the function that puts the method back."""
    inner = getattr(obj, name)
    own = obj.__dict__.get(name)     # an instance attribute (a patched solve) is put back too

    def timed(*args, **kwargs):
        c0 = time.thread_time()
        out = inner(*args, **kwargs)
        record.append((time.thread_time() - c0, out))
        return out
    setattr(obj, name, timed)

    def restore():
        if own is None:
            del obj.__dict__[name]
        else:
            setattr(obj, name, own)
    return restore


def _window(out: dict, ref, obstacles, steps: int) -> tuple[float, float]:
    """Tracking cost ``sum dt |q - q_r|^2`` and min clearance [m] over the first ``steps`` steps."""
    x = out["x"][:steps + 1]
    t = CONTROL_PERIOD * np.arange(x.shape[0])
    e = x[:, :5] - np.asarray(ref.sample(t))[:, :5]
    clear = np.inf
    for pos, vel, radius in obstacles:
        c = np.asarray(pos) + np.outer(t[:-1], vel)
        clear = min(clear, float(np.min(np.hypot(*(x[:-1, :2] - c).T) - radius)))
    return float(CONTROL_PERIOD * np.sum(e * e)), clear


def _closed_loop(ctrl: Nmpc, model, x0, ref, obstacles, steps: int,
                 repeats: int = 1) -> tuple[dict, dict]:
    """Run ``steps`` control steps ``repeats`` times; the figures (CPU ms of the steps pooled
    over the repeats, each run's cold first step not timed) and the first run.

    Repeats spread a row over more of the shared machine's load swings; the loop itself is
    deterministic, so cost and clearance are the first run's.
    """
    solves, arrays, relevance, governor = [], [], [], []
    records = (solves, arrays, relevance, governor)
    cpu, walls, runs = [], [], []
    for _ in range(repeats):
        ctrl.reset()
        marks = [len(r) for r in records]
        restore = [_cpu_timed(ctrl.solver, "solve", solves)]
        # the obstacle list's conversion to arrays, the relevance filter and the reference
        # governor: the parts of the step that grow with the obstacles in the scene
        for obj, name, record in ((cbf, "obstacle_arrays", arrays), (ctrl, "_relevant", relevance),
                                  (ctrl, "_govern", governor)):
            if hasattr(obj, name):
                restore.append(_cpu_timed(obj, name, record))
        try:
            runs.append(cl.run(ctrl, model, x0, ref, obstacles, steps * CONTROL_PERIOD))
        finally:
            for undo in restore:
                undo()
        for record, mark in zip(records, marks):
            del record[mark:mark + 1]                  # the cold first step
        cpu.append(runs[-1]["cpu_time"][1:] * 1e3)
        walls.append(runs[-1]["solve_time"][1:] * 1e3)
    out = runs[0]
    st = np.concatenate(cpu)
    cost, clearance = _window(out, ref, obstacles, steps)
    fig = {"median_ms": float(np.median(st)), "p95_ms": float(np.percentile(st, 95)),
           "max_ms": float(np.max(st)), "steps": int(st.size), "repeats": repeats,
           "wall_median_ms": float(np.median(np.concatenate(walls))),
           "iterations_mean": float(np.mean([r[1][3] for r in solves])),
           "failed_solves": int(sum(not r[1][1] for r in solves)),
           "fallbacks": int(out["fallback_count"]),
           "min_clearance_m": clearance, "tracking_cost": cost,
           "peak_tilt_deg": out["peak_tilt_deg"]}
    for key, record in (("arrays", arrays), ("relevance", relevance), ("governor", governor)):
        if record:
            ms = np.array([r[0] for r in record]) * 1e3
            fig[f"{key}_median_ms"] = float(np.median(ms))
            fig[f"{key}_p95_ms"] = float(np.percentile(ms, 95))
    return fig, out


def _converged_sqp(config: NmpcConfig, model) -> Nmpc:
    """The shipped SQP, but every step iterates until the step ``dw`` is below 1e-7."""
    ctrl = Nmpc(config.replace(sqp_iterations=30, initial_sqp_iterations=30), model)
    solve = ctrl.solver.solve
    # the solver stops early on convergence only on a cold step; ask for that on every step
    ctrl.solver.solve = lambda w0, p, first: solve(w0, p, True)
    return ctrl


def _print_rows(rows: dict, ours: float) -> None:
    print("| solver | median ms | p95 ms | max ms | timed steps | iterations / step "
          "| min clearance m | tracking cost | peak tilt deg | fallbacks | median / ours |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for name, f in rows.items():
        print(f"| {name} | {f['median_ms']:.2f} | {f['p95_ms']:.2f} | {f['max_ms']:.2f} | "
              f"{f['steps']} | {f['iterations_mean']:.1f} | {f['min_clearance_m']:.4f} | "
              f"{f['tracking_cost']:.4f} | {f['peak_tilt_deg']:.2f} | {f['fallbacks']} | "
              f"{f['median_ms'] / ours:.1f}x |")


def baselines(quick: bool) -> dict:
    model = BallbotModel()
    x0, ref, obstacles, duration = cl.scenario("paper_static")
    steps = 100 if quick else int(round(duration / CONTROL_PERIOD))
    cold_steps = 5 if quick else COLD_STEPS
    config = NmpcConfig()
    rows: dict = {}
    rows["sqp_rti/hpipm"], rti_out = _closed_loop(Nmpc(config, model), model, x0, ref,
                                                  obstacles, steps)
    rows["sqp_full/hpipm"], _ = _closed_loop(_converged_sqp(config, model), model, x0, ref,
                                             obstacles, steps)
    best = None
    builds = {}
    for hessian in ("exact", "limited-memory"):
        ctrl = Nmpc(config, model)
        t0 = time.monotonic()
        ctrl.solver = CompiledIpopt(ctrl, hessian, warm_start=True)
        builds[hessian] = {"build_s": round(time.monotonic() - t0, 1),
                           "compiled_now": ctrl.solver.built,
                           "so": ctrl.solver.path.name}
        fig, _ = _closed_loop(ctrl, model, x0, ref, obstacles, steps)
        fig.update(hessian=hessian, **builds[hessian])
        rows[f"ipopt_compiled_warm/{hessian}"] = fig
        if best is None or fig["median_ms"] < best["median_ms"]:
            best = fig
    rows["ipopt_best"] = dict(best)
    ctrl = Nmpc(config, model)
    ctrl.solver = IpoptSolver(ctrl.problem, config.replace(solver="ipopt", ipopt_hessian="exact"))
    rows["ipopt_cold_exact"], _ = _closed_loop(ctrl, model, x0, ref, obstacles, cold_steps)
    ours = rows["sqp_rti/hpipm"]["median_ms"]
    _print_rows(rows, ours)
    cost, clearance = _window(rti_out, ref, obstacles, cold_steps)
    rows["sqp_rti/hpipm"]["first_steps"] = {"steps": cold_steps, "tracking_cost": cost,
                                           "min_clearance_m": clearance}
    speedup = best["median_ms"] / ours
    print(f"\nCPU time of the step (time.thread_time), the cold first step untimed. IPOPT at "
          f"its best is the {best['hessian']} Hessian, compiled and warm-started: the shipped "
          f"sqp_rti/hpipm step is {speedup:.0f}x faster (median; p95 "
          f"{best['p95_ms'] / rows['sqp_rti/hpipm']['p95_ms']:.0f}x). Against the cold "
          f"exact-Hessian IPOPT: {rows['ipopt_cold_exact']['median_ms'] / ours:.0f}x; that row "
          f"covers the first {cold_steps} steps ({cold_steps * CONTROL_PERIOD:g} s), over which "
          f"sqp_rti/hpipm has tracking cost {cost:.4f} and min clearance {clearance:.4f} m. "
          "Compiled IPOPT set-up: "
          + ", ".join(f"{h} {b['build_s']:g} s "
                      f"({'C compiled now' if b['compiled_now'] else 'cached'})"
                      for h, b in builds.items()) + ".")
    rows["speedup_vs_ipopt_best"] = speedup
    return rows


def scaling(quick: bool, figure: Path) -> dict:
    model = BallbotModel()
    x0, ref, _, duration = cl.scenario("paper_static")
    steps = 100 if quick else int(round(duration / CONTROL_PERIOD))
    counts = (1, 10) if quick else (1, 4, 10, 40, 200)
    stages = (10, 20) if quick else (10, 20, 40)
    out: dict = {"obstacles": {}, "stages": {}}
    ctrl = Nmpc(NmpcConfig(), model)
    for count in counts:
        out["obstacles"][count], _ = _closed_loop(ctrl, model, x0, ref, scene(count), steps,
                                                  SCALING_REPEATS)
    step = NmpcConfig().step
    for n in stages:
        config = NmpcConfig(horizon=round(step * n, 9))
        out["stages"][n], _ = _closed_loop(Nmpc(config, model), model, x0, ref, scene(2), steps,
                                           SCALING_REPEATS)
    print("| scene | median ms | p95 ms | obstacle arrays median / p95 ms "
          "| relevance filter median / p95 ms | reference governor median / p95 ms "
          "| min clearance m | fallbacks |")
    print("|---|---|---|---|---|---|---|---|")
    rows = [(f"{c} obstacles, N = 10", f) for c, f in out["obstacles"].items()]
    rows += [(f"2 obstacles, N = {n} (T = {n * step:g} s)", f) for n, f in out["stages"].items()]
    for label, f in rows:
        arr, rel, gov = (f"{f[k + '_median_ms']:.3f} / {f[k + '_p95_ms']:.3f}"
                         if k + "_median_ms" in f else "-"
                         for k in ("arrays", "relevance", "governor"))
        print(f"| {label} | {f['median_ms']:.2f} | {f['p95_ms']:.2f} | {arr} | {rel} | {gov} | "
              f"{f['min_clearance_m']:.4f} | {f['fallbacks']} |")
    print(f"\nCPU time of the step over {SCALING_REPEATS} x {steps - 1} steps each "
          "(paper_static's reference; scene: the paper's two obstacles, then random ones off "
          "the path; 1 obstacle: the first only). The obstacle arrays (the estimates "
          "converted, cbf.obstacle_arrays), the relevance filter and the reference governor are "
          "part of the step.")
    _plot(out, figure)
    print(f"wrote {figure}")
    return out


def _plot(out: dict, figure: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_obs, ax_n) = plt.subplots(1, 2, figsize=(9, 3.6), constrained_layout=True)
    counts = sorted(out["obstacles"])
    for key, label in (("median_ms", "step median"), ("p95_ms", "step p95"),
                       ("arrays_median_ms", "obstacle arrays median"),
                       ("relevance_median_ms", "relevance filter median"),
                       ("governor_median_ms", "reference governor median")):
        ax_obs.plot(counts, [out["obstacles"][c].get(key, np.nan) for c in counts], "o-",
                    label=label)
    ax_obs.set(xscale="log", xlabel="obstacles in the scene", ylabel="CPU time [ms]",
               title="N = 10")
    ax_obs.legend()
    stages = sorted(out["stages"])
    for key, label in (("median_ms", "step median"), ("p95_ms", "step p95")):
        ax_n.plot(stages, [out["stages"][n][key] for n in stages], "o-", label=label)
    ax_n.set(xlabel=f"shooting intervals N (step {NmpcConfig().step * 1e3:g} ms)",
             ylabel="CPU time [ms]", title="2 obstacles")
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
