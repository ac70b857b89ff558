"""CBF-NMPC for the ballbot (eq. 25): balance, track and avoid, built once and warm-started.

Pure (numpy + CasADi; no rclpy). Usage (the do-mpc pattern)::

    controller = Nmpc(NmpcConfig(), BallbotModel())
    result = controller.step(StateEstimate(t_ns, x_hat, d_hat), reference, obstacles)
    result.u   # (3,) wheel torques [N m], always finite and within the bounds

The optimal control problem and its solvers are in :mod:`ballbot_control.nmpc.solvers`, the
fallbacks in :mod:`ballbot_control.nmpc.fallback`, the CBF and relevance filter in
:mod:`ballbot_control.nmpc.cbf`.

Design choices (see the README for the measurements behind them)
-----------------------------------------------------------------
* Horizon ``T = horizon`` (default 1.0 s; Table 1 has 0.5 s, docs/SAFETY.md says why) split
  into ``N = T / step`` shooting intervals (default 10; ``short_first_interval``, the default,
  makes the first one control period, 20 ms, then 9 x 0.109 s, so that the constraints hold at
  the state the command reaches before the next solve); the warm start is the previous plan
  interpolated on the new nodes. Options: :mod:`ballbot_control.nmpc.config`.
* Soft rows on every node after the first: tilt, ball speed, and the body rates
  (``body_rate_limit``, 5 rad/s: without it a one-iteration plan along a diverging guess spins
  the body and the next QP fails, docs/SAFETY.md).
* Cost: Table 1's ``Q = I_5`` on the coordinate error, velocity weights (``weights_qdot``, 0.1
  on the ball and yaw rates, 1.0 on the tilt rates: the damping that keeps a plant 20 % off the
  model upright, docs/SAFETY.md) that damp the tracking, input weight ``R = 0.1 I_3`` (Table 1 gives none), all scaled by
  each interval's ``dt`` (a Riemann sum of the paper's integral), plus the terminal cost
  ``e_N' P e_N`` with ``P`` the DARE solution of the RK4 linearization about upright with the
  same stage weights. Without constraints, near upright and with equal intervals the NMPC then
  reproduces the infinite-horizon LQR.
* CBF decay: ``gamma_k = 1 - exp(-lambda dt_k)`` from Table 1's ``lambda = 10``. The CBF holds
  at the shooting nodes of the nominal model; between nodes and under model error the plant can
  dip inside, so every safety radius is inflated by ``safety_margin`` (default 0.04 m,
  docs/SAFETY.md). ``min_h`` is reported with that radius.
* Preparation and feedback (:mod:`~ballbot_control.nmpc.preparation`): :meth:`Nmpc.prepare`,
  called once a command is out, linearizes the next step's QP along the shifted plan, with the
  reference, obstacles and disturbance estimate known then; the next :meth:`Nmpc.step` only
  fixes the initial state and solves that QP, unless its inputs changed beyond the tolerances
  (then it solves the step whole). The stage-0 linearization is then at the predicted state,
  not the estimate: the real-time iteration's usual split (docs/PERFORMANCE.md).
* Failure handling: a failed QP/NLP, a non-finite answer or a solve longer than
  ``time_budget`` [wall s] or a diverged plan (:data:`PLAN_TILT_SANITY`) uses the shifted
  previous solution for up to 0.2 s, then a balance-and-brake LQR;
  each use is counted in :attr:`NmpcResult.fallback_count`. ``time_budget = None`` disables the
  lateness test (lockstep runs, which must not depend on wall-clock timing).
"""

from __future__ import annotations

import math
import time

import numpy as np

from ballbot_control.nmpc import cbf
from ballbot_control.nmpc.config import NmpcConfig
from ballbot_control.nmpc.fallback import Fallback, discrete_linearization, dlqr
from ballbot_control.nmpc.preparation import (REFUSALS, Preparation, Tolerances, judge,
                                               posed_delay, reusable_reference)
from ballbot_control.nmpc.results import NmpcResult, StateEstimate
from ballbot_control.nmpc.solvers import OcpProblem, make_solver
from ballbot_control.reference.governor import govern
from ballbot_msgs_py.codegen_cache import BufferedCall, compiled
from ballbot_sim.dynamics import N_Q, N_U, N_X

__all__ = ["Nmpc", "NmpcConfig", "NmpcResult", "StateEstimate"]


#: A plan beyond any of these is no plan: the Gauss-Newton step diverged (a QP reported success
#: with CBF slacks of 1e4 m^2 in a tilted-start run, measured), and it must neither be sent nor
#: warm-start the next solve. Tilt [rad] (four times the bound), ball speed as a multiple of
#: speed_limit, CBF slack [m^2] (a slack of 1 m^2 is a plan through the middle of an obstacle).
PLAN_TILT_SANITY = math.radians(60.0)
PLAN_SPEED_SANITY = 5.0
PLAN_SLACK_SANITY = 1.0


class Nmpc:
    """Receding-horizon CBF-NMPC: build once, :meth:`step` every control period."""

    def __init__(self, config: NmpcConfig, model):
        self.config = cfg = config
        self.model = model
        n = cfg.stages
        a_d, b_d = discrete_linearization(model, cfg.step)
        q_st = cfg.step * np.diag(np.concatenate([cfg.weights_q, cfg.weights_qdot]))
        r_st = cfg.step * np.diag(cfg.weights_u)
        self.k_lqr, self.terminal_weight = dlqr(a_d, b_d, q_st, r_st)
        if abs(cfg.control_period - cfg.step) > 1e-12:
            a_c, b_c = discrete_linearization(model, cfg.control_period)
            k_fb, _ = dlqr(a_c, b_c, q_st / cfg.step * cfg.control_period,
                           r_st / cfg.step * cfg.control_period)
        else:
            k_fb = self.k_lqr
        self.n_slots = cfg.max_obstacles if cfg.use_cbf else 0
        self.problem = OcpProblem(model, cfg, self.terminal_weight, self.n_slots)
        self.solver = make_solver(self.problem, cfg)
        self.fallback = Fallback(k_fb, self.problem.node_times, cfg.torque_limit)
        self._w: np.ndarray | None = None
        self._w_t_ns = 0
        self._shift: tuple | None = None   # (shift [ns], the _shifted weights for it)
        self.steps = 0
        self.u_last = np.zeros(N_U)
        # compiled and called through buffers: on the path from estimate to command in real
        # time (253 -> 11 us and 79 -> 5 us against CasADi's interpreter, measured)
        self._rk4 = BufferedCall(compiled(model.rk4_function, enabled=cfg.compile))
        self._known_acceleration = BufferedCall(
            compiled(model.known_acceleration_function, enabled=cfg.compile))
        self._d_filtered = np.zeros(N_Q)
        self._d_t_ns: int | None = None
        self._preparation: Preparation | None = None
        #: steps answered by a prepared QP ("used") and why the others were not (see
        #: :func:`~ballbot_control.nmpc.preparation.judge`; "none": nothing was prepared)
        self.preparation_counts = dict.fromkeys(("used", *REFUSALS), 0)
        self._tolerances = Tolerances(int(round(cfg.preparation_time_tolerance * 1e9)),
                                      cfg.preparation_reference_tolerance,
                                      cfg.preparation_state_tolerance,
                                      cfg.preparation_disturbance_tolerance)

    def warm_up(self, keep: bool = False) -> None:
        """One cold solve at upright rest at t = 0 (loads the compiled code and the QP plugin,
        so the first real solve is not the slowest); zeroes the counters.

        With ``keep`` the solution stays as the warm start, so the first real step runs
        ``sqp_iterations`` instead of the cold ``initial_sqp_iterations`` (real time: the cold
        start took longer than a control period and missed the first deadline).
        """
        pr = self.problem
        slots = (self._relevant(np.zeros(N_X), cbf.obstacle_arrays((), 0)).slots
                 if self.n_slots else np.zeros(0))
        p = pr.pack(np.zeros(N_X), np.zeros(N_Q), np.zeros((pr.n + 1, N_X)), slots)
        try:
            w, ok, _, _ = self.solver.solve(np.zeros(pr.nw), p, True)
        except RuntimeError:
            w, ok = None, False
        self.reset()
        if keep and ok and np.isfinite(w).all():
            self._w, self._w_t_ns = w, 0
        self.steps = 0
        self.fallback.count_shifted = self.fallback.count_lqr = 0
        self.fallback.plan = None
        self.preparation_counts = dict.fromkeys(self.preparation_counts, 0)

    def predict(self, x0: np.ndarray, d_hat: np.ndarray, delay: float) -> np.ndarray:
        """The state ``delay`` [s] after ``x0`` under the last command (latency compensation).

        One RK4 step of the nominal model with the last emitted torque held, plus the
        disturbance estimate ``d_hat`` integrated as a constant acceleration.
        """
        x = self._rk4(x0, self.u_last, 0.0, delay)
        x[0:N_Q] += 0.5 * delay * delay * d_hat
        x[N_Q:] += delay * d_hat
        return x if np.isfinite(x).all() else np.asarray(x0, dtype=float)

    def known_acceleration(self, x: np.ndarray) -> np.ndarray:
        """The nominal model's ``f_known(x) = -M^-1 (C q_dot + G)`` (5,) at ``x`` (10,): what
        the ESO's ``q3`` holds besides the disturbance."""
        return self._known_acceleration(x)

    # ---- warm start ---------------------------------------------------------------------
    def _initial_guess(self, x0: np.ndarray, t_ns: int) -> tuple[np.ndarray, bool]:
        pr = self.problem
        if self._w is None:
            w = np.zeros(pr.nw)
            w[pr.ix] = x0
            return w, True
        w = self._shifted(t_ns)
        w[pr.ix[0]] = x0
        return w, False

    def _shifted(self, t_ns: int) -> np.ndarray:
        """The stored plan on the nodes of a problem posed at ``t_ns``: states and inputs
        interpolated linearly on the old plan's clock and held past its end."""
        pr = self.problem
        shift_ns = t_ns - self._w_t_ns
        if self._shift is None or self._shift[0] != shift_ns:
            # the interpolation weights depend on the shift alone: one control period, nearly
            # always, so they are computed once
            nodes = pr.node_times
            grid = nodes + shift_ns * 1e-9   # the new nodes on the old plan's clock
            j = np.clip(np.searchsorted(nodes, grid, side="right") - 1, 0, pr.n - 1)
            frac = np.clip((grid - nodes[j]) / (nodes[j + 1] - nodes[j]), 0.0, 1.0)[:, None]
            # inputs live on the first N nodes: interpolate on those, hold the last
            ju = np.minimum(j[:-1], pr.n - 2) if pr.n > 1 else np.zeros(pr.n, dtype=int)
            fu = (np.clip((grid[:-1] - nodes[ju]) / (nodes[ju + 1] - nodes[ju]), 0.0, 1.0)[:, None]
                  if pr.n > 1 else np.zeros((pr.n, 1)))
            self._shift = (shift_ns, j, frac, ju, fu, np.minimum(ju + 1, pr.n - 1))
        _, j, frac, ju, fu, ju_next = self._shift
        xs, us = pr.states(self._w), pr.inputs(self._w)
        w = np.zeros(pr.nw)
        w[pr.ix] = xs[j] + frac * (xs[j + 1] - xs[j])
        w[pr.iu] = us[ju] + fu * (us[ju_next] - us[ju])
        return w

    def reset(self) -> None:
        """Forget the warm start (the next step runs ``initial_sqp_iterations``) and the
        filtered disturbance."""
        self._w = None
        self._d_filtered = np.zeros(N_Q)
        self._d_t_ns = None
        self._preparation = None

    def filter_disturbance(self, d_hat: np.ndarray, t_ns: int) -> np.ndarray:
        """The low-passed d_hat (5,) for the step at ``t_ns``: ``d_f += a (d_hat - d_f)``,
        ``a = 1 - exp(-dt / disturbance_filter)``, ``dt`` the time since the previous step [s],
        starting from zero (so the first estimates, before the ESO has settled, enter gently).

        Why: under a plant off the model d_hat holds ``(b_plant - b_model) u_{k-1}`` and the state
        dependent part of the error, which the ESO's 270 rad/s poles pass within one 20 ms period;
        fed in raw, each period's plan answers the previous command's own echo (measured in
        docs/SAFETY.md: the closed loop fell over at +20 % mass / COM / inertia).
        """
        tau = self.config.disturbance_filter
        if tau <= 0.0:
            return d_hat
        if self._d_t_ns is not None and t_ns == self._d_t_ns:   # the same instant again
            return self._d_filtered.copy()
        if self._d_t_ns is None or t_ns < self._d_t_ns:
            a = 1.0 - math.exp(-self.config.control_period / tau)
        else:
            a = 1.0 - math.exp(-(t_ns - self._d_t_ns) * 1e-9 / tau)
        self._d_filtered = self._d_filtered + a * (d_hat - self._d_filtered)
        self._d_t_ns = t_ns
        return self._d_filtered.copy()

    # ---- one control step ---------------------------------------------------------------
    def step(self, estimate: StateEstimate, reference, obstacles=(), delay: float = 0.0
             ) -> NmpcResult:
        """Solve for the torques at ``estimate.stamp_ns``.

        With ``delay`` > 0 [s] (real time: the expected time from the estimate's stamp until the
        torque acts on the plant) the estimate is first predicted forward by ``delay`` under the
        last command (:meth:`predict`) and the problem is posed at ``stamp + delay``.

        Parameters
        ----------
        estimate : StateEstimate
        reference : object with ``sample(times) -> (K, 10)``
            See :mod:`ballbot_control.reference.trajectory`; times in s of sim time.
        obstacles : sequence of ObstacleEstimate-like objects
            ``position`` (at ``stamp_ns``), ``velocity``, ``radius``, ``stamp_ns``, ``id``.
        """
        cfg, pr = self.config, self.problem
        t_ns = int(estimate.stamp_ns)
        x0 = np.asarray(estimate.x, dtype=float).reshape(N_X)
        d_hat = np.asarray(estimate.d_hat, dtype=float).reshape(N_Q)
        if not cfg.use_disturbance_compensation or not np.isfinite(d_hat).all():
            d_hat = np.zeros(N_Q)
        d_hat = self.filter_disturbance(d_hat, t_ns)
        t0 = time.perf_counter()
        if not np.isfinite(x0).all():
            u = self.fallback.lqr(x0)
            self.fallback.count_lqr += 1
            return self._result(u, None, "non-finite estimate", False, 0, 0.0, None, "lqr")
        prep, self._preparation = self._preparation, None
        delay = posed_delay(prep, t_ns, delay, self._tolerances)
        if delay > 0.0:
            x0 = self.predict(x0, d_hat, delay)
            t_ns += int(round(delay * 1e9))
        x_ref = reusable_reference(prep, t_ns, reference)
        if x_ref is None:
            x_ref = self._sample(reference, t_ns)
        verdict = "none"
        if prep is not None:
            verdict = judge(prep, t_ns, x_ref, frozenset(int(o.id) for o in obstacles), x0,
                            d_hat, self._tolerances)
        if cfg.preparation:
            self.preparation_counts[verdict or "used"] += 1
        if not verdict:
            rel, blocked = prep.relevant, prep.blocked
            try:
                w, ok, status, iters = self.solver.feedback(x0)
            except RuntimeError as exc:
                w, ok, status, iters = None, False, f"solver error: {exc}"[:200], 0
        else:
            prep = None
            p, rel, blocked, _ = self._pose(t_ns, x0, d_hat, reference, x_ref, obstacles)
            w0, first = self._initial_guess(x0, t_ns)
            try:
                w, ok, status, iters = self.solver.solve(w0, p, first)
            except RuntimeError as exc:  # a solver plugin error is a failed solve, not a crash
                w, ok, status, iters = w0, False, f"solver error: {exc}"[:200], 0
        solve_time = time.perf_counter() - t0
        late = cfg.time_budget is not None and solve_time > cfg.time_budget
        ok = ok and w is not None and np.isfinite(w).all()
        if ok and not self._plausible(w):
            ok, status = False, "plan diverged (tilt, speed or CBF slack out of range)"
        self.steps += 1
        if ok:
            # warm start even when late; a diverged plan never becomes the warm start (a
            # one-iteration step from it linearized far from the truth: gaps of 1e7 made every
            # following QP infeasible, measured), a failed solve keeps the old one
            self._w, self._w_t_ns = w, t_ns
        if ok and not late:
            inputs = pr.inputs(w)
            self.fallback.accept(inputs, t_ns)
            return self._result(self.fallback.clip(inputs[0]), w, status, True, iters,
                                solve_time, rel, "none", blocked, prep)
        u, kind = self.fallback.command(x0, t_ns)   # a failed solve keeps the old warm start
        return self._result(u, w if ok else None, status + (" (late)" if late else ""), False,
                            iters, solve_time, rel, kind, blocked, prep)

    def prepare(self, t_ns: int, reference, obstacles=()) -> bool:
        """Preparation phase of the next step, posed at ``t_ns`` [ns]; call it once the command
        is sent (the real-time iteration's split: docs/PERFORMANCE.md).

        The stored plan is shifted onto the next step's nodes and the QP is linearized along
        it, with the reference sampled, the obstacles predicted and the governor and relevance
        filter run for ``t_ns`` at the plan's own state there. The next :meth:`step` posed at
        ``t_ns`` then only fixes the initial state and solves the QP, provided its inputs are
        still those (:func:`~ballbot_control.nmpc.preparation.judge`); otherwise it runs the
        whole step. Returns whether a QP was prepared (not without a plan, with
        ``preparation`` off or on a layout that cannot).
        """
        cfg, pr = self.config, self.problem
        self._preparation = None
        if not (cfg.preparation and self._w is not None
                and getattr(self.solver, "can_prepare", False)):
            return False
        t0 = time.perf_counter()
        t_ns = int(t_ns)
        w0 = self._shifted(t_ns)
        x_pred = w0[pr.ix[0]]
        if not np.isfinite(w0).all():
            return False
        x_ref_sampled = self._sample(reference, t_ns)
        p, rel, blocked, ids = self._pose(t_ns, x_pred, self._d_filtered, reference,
                                          x_ref_sampled, obstacles)
        try:
            self.solver.prepare(w0, p)
        except RuntimeError:
            return False
        self._preparation = Preparation(t_ns, x_ref_sampled, frozenset(int(i) for i in ids),
                                        rel, blocked, time.perf_counter() - t0, x_pred.copy(),
                                        self._d_filtered.copy(), reference)
        return True

    def _sample(self, reference, t_ns: int) -> np.ndarray:
        """The reference (N+1, 10) at the nodes of a problem posed at ``t_ns``."""
        pr = self.problem
        times = t_ns * 1e-9 + pr.node_times
        return np.asarray(reference.sample(times), dtype=float).reshape(pr.n + 1, N_X)

    def _pose(self, t_ns, x0, d_hat, reference, x_ref, obstacles):
        """The problem's parameters at ``t_ns`` from the state ``x0`` (10,), ``d_hat`` (5,) and
        the sampled reference ``x_ref`` (left unchanged): ``(p, relevant, blocked, ids)``, with
        the obstacles predicted to ``t_ns``, the governor and the relevance filter run at
        ``x0``, and ``ids`` the ids of every obstacle seen."""
        arrays = cbf.obstacle_arrays(obstacles, t_ns)
        blocked = 0
        if self.config.use_reference_governor and arrays[0].shape[0]:
            x_ref, blocked = self._govern(reference, x_ref, x0, arrays)
        rel = self._relevant(x0, arrays)
        p = self.problem.pack(x0, d_hat, x_ref, rel.slots if self.n_slots else np.zeros(0),
                              self.u_last)
        return p, rel, blocked, arrays[3]

    def _plausible(self, w: np.ndarray) -> bool:
        """Whether the solution ``w`` is a plan at all (see :data:`PLAN_TILT_SANITY`)."""
        pr = self.problem
        states = pr.states(w)
        # ndarray methods, not np.max: its wrapper is a few us a call, on every step
        if np.abs(states[:, 2:4]).max() > PLAN_TILT_SANITY:
            return False
        if np.hypot(states[:, 5], states[:, 6]).max() > PLAN_SPEED_SANITY * self.config.speed_limit:
            return False
        return not (self.n_slots and pr.slacks(w).max() > PLAN_SLACK_SANITY)

    def fallback_step(self, estimate: StateEstimate, status: str) -> NmpcResult:
        """No solve (e.g. a stale real-time estimate): the LQR on the estimate, counted.

        The LQR, not the shifted plan: the plan is open loop, and a run of stale estimates
        under load would otherwise replay it for up to a whole horizon.
        """
        x0 = np.asarray(estimate.x, dtype=float).reshape(N_X)
        self.fallback.count_lqr += 1
        self._preparation = None
        return self._result(self.fallback.lqr(x0), None, status, False, 0, 0.0, None, "lqr")

    def _govern(self, reference, x_ref, x0, arrays) -> tuple[np.ndarray, int]:
        """The governed reference (see :mod:`ballbot_control.reference.governor`)."""
        cfg, pr = self.config, self.problem
        end = getattr(reference, "end_time", None)
        goal = (np.asarray(reference.sample(np.array([end])), dtype=float).reshape(-1)[0:2]
                if end is not None else x_ref[-1, 0:2])
        c, v, r, _ = arrays
        bodies = r + cfg.robot_radius
        out = govern(x_ref, pr.node_times, goal, x0[0:2], c, v, bodies + cfg.safety_margin,
                     cfg.stop_distance, bodies if cfg.closed_gaps else None)
        return out.x_ref, out.blocked

    def _relevant(self, x0, arrays) -> cbf.Relevant:
        cfg = self.config
        if not self.n_slots:
            return cbf.Relevant(np.zeros(0), [], 0, 0)
        c, v, r, ids = arrays
        return cbf.select_relevant(x0[0:2], float(np.hypot(x0[5], x0[6])), c, v, r, ids,
                                   self.n_slots, cfg.horizon,
                                   cfg.robot_radius + cfg.safety_margin,
                                   cfg.reach_speed, cfg.relevance_margin, cfg.mover_margin)

    def _result(self, u, w, status, success, iters, solve_time, rel, kind,
                blocked: int = 0, prep: Preparation | None = None) -> NmpcResult:
        pr = self.problem
        if w is None:
            states = np.full((pr.n + 1, N_X), np.nan)
            inputs = np.full((pr.n, N_U), np.nan)
            slack = math.nan
        else:
            states, inputs = pr.states(w), pr.inputs(w)
            slack = float(pr.slacks(w).max()) if self.n_slots else 0.0
        min_h = math.inf
        if rel is not None and rel.count and w is not None:
            slots = rel.slots.reshape(-1, cbf.SLOT_SIZE)[:rel.count]
            h = cbf.barrier_values(states[:, 0:2], pr.node_times, slots[:, 0:2],
                                   slots[:, 2:4], slots[:, 4])
            min_h = float(np.min(h))
        self.u_last = self.fallback.clip(u)
        return NmpcResult(
            u=self.u_last, states=states, inputs=inputs, status=status,
            success=success, iterations=int(iters), solve_time=float(solve_time),
            slack_max=slack, min_h=min_h, active_obstacles=rel.count if rel else 0,
            fallback=kind, fallback_count=self.fallback.count,
            obstacle_ids=tuple(rel.ids) if rel else (), reference_blocked=int(blocked),
            prepared=prep is not None, prepare_time=prep.prepare_time if prep else 0.0)
