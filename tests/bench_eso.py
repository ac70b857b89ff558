"""ESO accuracy benchmark: closed loop (discrete LQR on the estimate), D(t) of eq. (26).

``run(quick)`` returns named figures: tilt- and rate-estimate RMS errors versus measurement rate
(200 / 500 / 1000 Hz) and hold (FOH / ZOH), the plant-mismatch case (+20 % m_a, +10 % l) and the
cost of one observer update. The closed-loop helpers are shared with ``tests/test_eso.py``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from ballbot_control.eso.observer import EsoConfig, ExtendedStateObserver
from ballbot_msgs_py.codegen_cache import compiled
from ballbot_sim.dynamics import BallbotModel, ModelParams, paper_disturbance

PLANT_STEP = 0.001
CONTROL_PERIOD = 0.02


def discrete_lqr(model: BallbotModel, period: float = CONTROL_PERIOD) -> np.ndarray:
    """Gain K (3, 10) of a discrete LQR (ZOH over ``period``) about upright: u = -K x."""
    a, b = model.linearize()
    n, m = a.shape[0], b.shape[1]
    big = np.zeros((n + m, n + m))
    big[:n, :n], big[:n, n:] = a, b
    ex = scipy.linalg.expm(big * period)
    ad, bd = ex[:n, :n], ex[:n, n:]
    q = np.diag([10.0, 10.0, 100.0, 100.0, 10.0, 1.0, 1.0, 1.0, 1.0, 1.0])
    r = np.eye(m)
    p = scipy.linalg.solve_discrete_are(ad, bd, q, r)
    return np.linalg.solve(r + bd.T @ p @ bd, bd.T @ p @ ad)


@dataclass
class LoopResult:
    """Time series of a closed-loop run at the measurement instants (after the first)."""

    t: np.ndarray        # (N,) [s]
    x: np.ndarray        # (N, 10) true state
    q_hat: np.ndarray    # (N, 5)
    qd_hat: np.ndarray   # (N, 5)
    f_hat: np.ndarray    # (N, 5) q3_hat
    f_true: np.ndarray   # (N, 5) true total disturbance -M^-1 (C qd + G) - M^-1 D (true plant)

    def rms(self, t_from: float = 0.5) -> dict[str, float]:
        """RMS estimation errors after ``t_from`` [s]: tilt [deg], tilt rate [deg/s], x [m], x_dot."""
        k = self.t >= t_from
        e_q = self.q_hat[k] - self.x[k, :5]
        e_v = self.qd_hat[k] - self.x[k, 5:]
        tilt = np.sqrt(np.mean(e_q[:, 2:4] ** 2))
        rate = np.sqrt(np.mean(e_v[:, 2:4] ** 2))
        return {
            "tilt_rms_deg": math.degrees(tilt),
            "tilt_rate_rms_deg_s": math.degrees(rate),
            "yaw_rms_deg": math.degrees(np.sqrt(np.mean(e_q[:, 4] ** 2))),
            "yaw_rate_rms_deg_s": math.degrees(np.sqrt(np.mean(e_v[:, 4] ** 2))),
            "position_rms_m": float(np.sqrt(np.mean(e_q[:, :2] ** 2))),
            "velocity_rms_m_s": float(np.sqrt(np.mean(e_v[:, :2] ** 2))),
            "max_tilt_err_deg": math.degrees(float(np.max(np.abs(e_q[:, 2:4])))),
            "max_true_tilt_deg": math.degrees(float(np.max(np.abs(self.x[k, 2:4])))),
        }


def closed_loop(duration: float = 5.0, measurement_rate: float = 500.0, hold: str = "foh",
                plant_params: ModelParams | None = None, x0=None, feedback: str = "estimate",
                disturbance: str = "paper") -> LoopResult:
    """Plant (RK4, 1 ms, D(t) of eq. 26) + ESO at ``measurement_rate`` + LQR at 50 Hz.

    The ESO and the LQR use the nominal Table 1 model; the plant uses ``plant_params``. The LQR acts
    on the ESO estimate (``feedback="estimate"``, as the real controller must) or on the true state.
    """
    nominal = BallbotModel()
    plant = BallbotModel(plant_params) if plant_params is not None else nominal
    period = 1.0 / measurement_rate
    steps = int(round(period / PLANT_STEP))
    assert abs(steps * PLANT_STEP - period) < 1e-12
    per_control = int(round(CONTROL_PERIOD / period))
    step = compiled(plant.integrator(PLANT_STEP, steps, disturbance))
    gain = discrete_lqr(nominal)
    eso = ExtendedStateObserver(nominal, EsoConfig(sample_period=period, measurement_hold=hold))
    x = np.zeros(10) if x0 is None else np.asarray(x0, dtype=float)
    eso.update(x[:5], np.zeros(3))
    n = int(round(duration / period))
    out = {k: np.zeros((n, w)) for k, w in (("x", 10), ("q", 5), ("v", 5), ("f", 5), ("ft", 5))}
    u = np.zeros(3)
    for k in range(n):
        if k % per_control == 0:
            est = eso.estimate
            u = -gain @ (est.state if feedback == "estimate" else x)
        t0 = k * period
        x = np.asarray(step(x, u, t0)).ravel()
        est = eso.update(x[:5], u, period)
        t1 = (k + 1) * period
        d = paper_disturbance(t1) if disturbance == "paper" else np.zeros(5)
        out["x"][k], out["q"][k], out["v"][k], out["f"][k] = x, est.q1, est.q2, est.q3
        out["ft"][k] = plant.known_acceleration(x) - np.linalg.solve(plant.mass_matrix(x[:5]), d)
    t = (np.arange(n) + 1) * period
    return LoopResult(t=t, x=out["x"], q_hat=out["q"], qd_hat=out["v"], f_hat=out["f"],
                      f_true=out["ft"])


def update_cost_us(n: int = 2000) -> float:
    """Wall time of one ExtendedStateObserver.update [us] (compiled model functions)."""
    eso = ExtendedStateObserver(BallbotModel())
    eso.update(np.zeros(5), np.zeros(3))
    q = np.array([0.0, 0.0, 0.01, -0.01, 0.0])
    u = np.array([0.1, -0.1, 0.05])
    start = time.perf_counter()
    for _ in range(n):
        eso.update(q, u)
    return (time.perf_counter() - start) / n * 1e6


def run(quick: bool = False) -> dict:
    """Figures of the ESO; prints a markdown table."""
    duration = 2.0 if quick else 5.0
    figures: dict[str, float] = {}
    rows = []
    for hold in ("foh", "zoh"):
        for rate in (200.0, 500.0, 1000.0):
            r = closed_loop(duration, rate, hold).rms()
            figures[f"tilt_rms_deg_{hold}_{int(rate)}hz"] = r["tilt_rms_deg"]
            figures[f"tilt_rate_rms_deg_s_{hold}_{int(rate)}hz"] = r["tilt_rate_rms_deg_s"]
            rows.append((f"{hold} {int(rate)} Hz", r))
    x0 = np.zeros(10)
    x0[2] = math.radians(5.0)
    for hold in ("foh", "zoh"):
        for rate in (200.0, 500.0, 1000.0):
            r = closed_loop(1.5, rate, hold, x0=x0, disturbance="none").rms(t_from=0.0)
            figures[f"recovery_max_tilt_err_deg_{hold}_{int(rate)}hz"] = r["max_tilt_err_deg"]
            rows.append((f"5 deg, no D, {hold} {int(rate)} Hz", r))
    mismatch = ModelParams().replace(m_a=4.65 * 1.2, l=0.5 * 1.1)
    r = closed_loop(duration, 500.0, "foh", plant_params=mismatch).rms()
    figures["mismatch_tilt_rms_deg"] = r["tilt_rms_deg"]
    figures["mismatch_tilt_rate_rms_deg_s"] = r["tilt_rate_rms_deg_s"]
    figures["mismatch_max_tilt_err_deg"] = r["max_tilt_err_deg"]
    rows.append(("mismatch foh 500 Hz", r))
    figures["update_us"] = update_cost_us(500 if quick else 2000)
    print("| case | tilt RMS [deg] | tilt-rate RMS [deg/s] | yaw RMS [deg] | pos RMS [m] "
          "| vel RMS [m/s] | max tilt err [deg] |")
    print("|---|---|---|---|---|---|---|")
    for name, r in rows:
        print(f"| {name} | {r['tilt_rms_deg']:.3g} | {r['tilt_rate_rms_deg_s']:.3g} "
              f"| {r['yaw_rms_deg']:.3g} | {r['position_rms_m']:.3g} | {r['velocity_rms_m_s']:.3g} "
              f"| {r['max_tilt_err_deg']:.3g} |")
    print(f"\nESO update: {figures['update_us']:.1f} us")
    return figures


if __name__ == "__main__":
    run()
