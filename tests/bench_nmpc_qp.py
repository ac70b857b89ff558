"""The RTI's QP plumbing, lever by lever: step times and torques against the reference path.

``run(quick)`` drives the paper_static closed loop (plant = the model's 1 ms RK4 with D(t), the
controller on the true state every 20 ms) with the reference controller, and steps every other
variant on the same states at the same instants, the order rotating from step to step so that
load and caches hit them alike. Variants (all sqp_rti/hpipm on the stage-wise layout):

* ``reference``: the separate stage function, the QP data in numpy, the QP called with numpy
  arguments (``RtiSolver(..., fused=False)``);
* ``one compiled call``: one compiled function emits the QP's arrays; it and the QP are
  called plainly (CasADi converts each argument and result);
* ``+ buffered QP``: the same arrays written into the QP's input buffers, the QP called
  through ``Function.buffer()``;
* ``+ prepared ahead``: the same, with each step's QP prepared after the previous command
  (``Nmpc.prepare``), so the step times only the feedback phase; the preparation's own time is
  reported beside it;
* ``+ hpipm direct`` (the default in nmpc_node where its library loads): the same, with hpipm
  called directly on a BLASFEO built for AVX2 + FMA (``hpipm_binding: direct``,
  ``ballbot_control.nmpc.hpipm_direct``). The variants above call CasADi's plugin.

Per variant and horizon: the step's CPU time (``time.thread_time``) and wall time, median and
p95 over the steps after the cold first one, and the largest first-torque difference to the
reference over the loop [N m]. N = 10 is the default (1.0 s in 0.1 s steps); N = 20 halves the
step. Benchmarks measure; they never assert.
"""

from __future__ import annotations

import dataclasses
import os
import time

import casadi
import numpy as np

from ballbot_control.nmpc.controller import Nmpc, NmpcConfig, StateEstimate
from ballbot_control.nmpc.rti import RtiSolver
from ballbot_msgs_py.obstacle_markers import ObstacleEstimate
from ballbot_sim.dynamics import BallbotModel
from tests import nmpc_closed_loop as cl


#: the variant that prepares each step's QP after the previous command
PREPARED = "+ prepared ahead"
#: the same, with hpipm called directly
DIRECT = "+ hpipm direct"


def _unbuffered(solver: RtiSolver) -> None:
    """Make ``solver`` call its compiled QP-data function and its QP plugin plainly (CasADi
    converts every argument and result), instead of through buffers."""
    buffered, backend = solver.buffered, solver.backend
    sparsity = backend.qp.sparsity_in("a")
    data = solver.qp_function

    def solve(w):
        a, g, lba, uba, lbx, ubx = data(w, buffered.p)
        sol, stats = backend.solve(dict(
            h=solver.h, g=g, a=casadi.DM(sparsity, a), lba=lba, uba=uba, lbx=lbx, ubx=ubx,
            x0=buffered.args["x0"], lam_a0=solver.lam_a, lam_x0=solver.lam_x))
        return (np.asarray(sol["x"]).ravel(), np.asarray(sol["lam_a"]).ravel(),
                np.asarray(sol["lam_x"]).ravel(), stats)

    buffered.solve = solve


def variants(cfg: NmpcConfig, model: BallbotModel) -> dict[str, Nmpc]:
    """The reference controller first, then each lever added (the direct call where its
    library loads)."""
    plugin = dataclasses.replace(cfg, hpipm_binding="casadi")
    reference = Nmpc(plugin, model)
    reference.solver = RtiSolver(reference.problem, plugin, reference.solver.layout, fused=False)
    one_call = Nmpc(plugin, model)
    _unbuffered(one_call.solver)
    out = {"reference": reference, "one compiled call": one_call,
           "+ buffered QP": Nmpc(plugin, model), PREPARED: Nmpc(plugin, model)}
    direct = Nmpc(dataclasses.replace(cfg, hpipm_binding="auto"), model)
    if direct.solver.backend.binding == "direct":
        out[DIRECT] = direct
    return out


def lockstep(controllers: dict[str, Nmpc], model, duration: float) -> dict:
    """paper_static driven by the first controller; every controller stepped on its states."""
    x0, ref, obstacles, _ = cl.scenario("paper_static")
    plant = cl.plant(model, "paper")
    names = list(controllers)
    cpu = {n: [] for n in names}
    wall = {n: [] for n in names}
    prep_cpu = {n: [] for n in names}
    du = {n: 0.0 for n in names}
    fallbacks = {n: 0 for n in names}
    x = np.asarray(x0, dtype=float)
    for k in range(int(round(duration / 0.02))):
        t_ns = k * cl.CONTROL_NS
        t = t_ns * 1e-9
        seen = [ObstacleEstimate(i, np.asarray(o[0]) + np.asarray(o[1]) * t, np.asarray(o[1]),
                                 o[2], t_ns) for i, o in enumerate(obstacles)]
        order = names[k % len(names):] + names[:k % len(names)]
        out = {}
        for name in order:
            c0, w0 = time.thread_time(), time.perf_counter()
            out[name] = controllers[name].step(StateEstimate(t_ns, x), ref, seen)
            cpu[name].append(time.thread_time() - c0)
            wall[name].append(time.perf_counter() - w0)
        for name in names:
            du[name] = max(du[name], float(np.max(np.abs(out[name].u - out[names[0]].u))))
            fallbacks[name] = out[name].fallback_count
        for name in order:
            if name in (PREPARED, DIRECT):
                c0 = time.thread_time()
                controllers[name].prepare(t_ns + cl.CONTROL_NS, ref, seen)
                prep_cpu[name].append(time.thread_time() - c0)
        x = np.asarray(plant(x, out[names[0]].u, t)).ravel()
    figures = {}
    for name in names:
        c, w = np.array(cpu[name][1:]) * 1e3, np.array(wall[name][1:]) * 1e3
        figures[name] = {
            "cpu_median_ms": float(np.median(c)), "cpu_p95_ms": float(np.percentile(c, 95)),
            "wall_median_ms": float(np.median(w)), "wall_p95_ms": float(np.percentile(w, 95)),
            "max_du_Nm": du[name], "fallbacks": fallbacks[name], "steps": int(c.size)}
        if prep_cpu[name]:
            pc = np.array(prep_cpu[name][1:]) * 1e3
            figures[name].update(prepare_cpu_median_ms=float(np.median(pc)),
                                 prepare_cpu_p95_ms=float(np.percentile(pc, 95)),
                                 prepared_share=controllers[name].preparation_counts["used"]
                                 / max(1, controllers[name].steps))
    return figures


def run(quick: bool = False) -> dict:
    model = BallbotModel()
    duration = 4.0 if quick else cl.scenario("paper_static")[3]
    figures: dict = {"load_before": os.getloadavg()[0]}
    rows = []
    for step in (0.1, 0.05):
        cfg = NmpcConfig(horizon=1.0, step=step)
        res = lockstep(variants(cfg, model), model, duration)
        for name, fig in res.items():
            figures[f"N{cfg.stages}_{name}"] = fig
            rows.append((cfg.stages, name, fig))
    figures["load_after"] = os.getloadavg()[0]
    print("| N | QP path | CPU median / p95 [ms] | wall median / p95 [ms] "
          "| max du vs reference [N m] | fallbacks | preparation CPU median / p95 [ms] |")
    print("|---|---|---|---|---|---|---|")
    for n, name, f in rows:
        prep = (f"{f['prepare_cpu_median_ms']:.2f} / {f['prepare_cpu_p95_ms']:.2f} "
                f"({100 * f['prepared_share']:.0f} % of the steps prepared)"
                if "prepare_cpu_median_ms" in f else "")
        print(f"| {n} | {name} | {f['cpu_median_ms']:.2f} / {f['cpu_p95_ms']:.2f} | "
              f"{f['wall_median_ms']:.2f} / {f['wall_p95_ms']:.2f} | {f['max_du_Nm']:.1e} | "
              f"{f['fallbacks']} | {prep} |")
    print(f"\npaper_static, {rows[0][2]['steps']} timed steps per variant, all stepped on the "
          f"reference's states in rotating order; 1-min load average {figures['load_before']:.1f} "
          f"before, {figures['load_after']:.1f} after (2 cores).")
    return figures


if __name__ == "__main__":
    run(quick=False)
