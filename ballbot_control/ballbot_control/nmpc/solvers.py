"""The NMPC's optimal control problem (multiple shooting) and its solvers.

Pure (numpy + CasADi). :class:`OcpProblem` builds, once, the NLP

``min_w f(w, p)  s.t.  lbg <= g(w, p) <= ubg,  lbw <= w <= ubw``

with ``w = [X (10 x (N+1)), U (3 x N), S (M x N), S_tilt (N)]`` stacked column by column, and a parameter
vector of fixed size ``p = [x_0 (10), d_hat (5), X_ref (10 x (N+1)), slots (5 M)]``.

* Dynamics: ``x_{k+1} = F(x_k, u_k)``, one RK4 step of ``x_dot = f(x, u, 0) + [0; d_hat]``
  (the ESO's total-disturbance residual ``d_hat`` [generalized accelerations], held constant).
* Cost: ``sum_k dt (||x_k - x_ref,k||^2_W + u_k' R u_k) + ||x_N - x_ref,N||^2_P +
  sum (rho_1 s + rho_2 s^2)``, ``W = diag(weights_q, weights_qdot)``, ``P`` the DARE solution.
  The cost is quadratic in ``w``, so its Hessian is a constant matrix: the Gauss-Newton SQP
  below uses it exactly and only neglects the constraints' curvature.
* CBF: per stage and slot, ``h(F(x_k, u_k), t_{k+1}) - (1 - gamma) h(x_k, t_k) + s_{k,i} >= 0``
  (:mod:`ballbot_control.nmpc.cbf`), ``s >= 0``.
* Bounds: ``|u| <= torque_limit`` (hard). Tilt: ``|phi_x|, |phi_y| <= tilt_limit + s_tilt,k``
  speed: the ball velocity inside an octagon inscribed in ``|v| <= speed_limit``, and body
  rates: ``|phi_x_dot|, |phi_y_dot|, |psi_dot| <= body_rate_limit``
  (:func:`soft_rows`), for ``x_1 .. x_N`` with one slack ``>= 0`` per kind and stage, weighted by
  ``tilt_slack_weight_l1 / _l2``: soft, so that a state at k = 0 beyond a limit (or one the
  torque bounds cannot bring back in one step) never makes the problem infeasible. Stage 0 is
  the estimate itself and carries no such row.

The stage function (RK4 step plus CBF residuals) is one SX function mapped over the horizon, so
derivatives stay small and the generated C code loops over stages.

Solvers
-------
``ipopt``    the reference: IPOPT, exact Hessian, ``expand=True``, warm-started primal.
``sqp_rti``  real-time iterations: per control step a fixed number (default 1) of Gauss-Newton
             SQP iterations from the shifted previous solution, each one QP solved by a CasADi
             conic plugin (``hpipm`` on a stage-wise layout by default, with
             ``piqp`` as its backup; ``piqp``, ``osqp``, ``qpoases`` selectable). The QP data
             (constraints, their Jacobian, cost gradient) come from one compiled function
             (:func:`ballbot_msgs_py.codegen_cache.compiled`).
"""

from __future__ import annotations

import dataclasses
import os
import tempfile
import time

import casadi
import numpy as np

from ballbot_control.nmpc import cbf
from ballbot_sim.dynamics import N_Q, N_U, N_X


#: unit directions of the speed octagon's rows (ball velocity x_dot, y_dot)
SPEED_DIRECTIONS = ((1.0, 0.0), (0.0, 1.0), (np.sqrt(0.5), np.sqrt(0.5)),
                    (np.sqrt(0.5), -np.sqrt(0.5)))


def soft_rows(cfg) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The soft state rows of one stage: ``lb <= coef x_{k+1} + sign s_k <= ub``.

    Four tilt rows (``phi_x - s <= tilt``, ``phi_x + s >= -tilt``, likewise ``phi_y``), then eight
    speed rows: the ball velocity's component along each of :data:`SPEED_DIRECTIONS` within
    ``+/- (speed_limit - speed_margin) cos(22.5 deg)``, an octagon inscribed in the circle of
    radius ``speed_limit - speed_margin`` [m/s], so every speed the rows admit is within the
    limit with room for the closed loop's ripple above the plan. All rows of a
    stage use its slacks: the tilt rows ``s_k,0`` [rad], the speed rows ``s_k,1`` [m/s] (its own,
    so that a speed excess never buys tilt, weighted by ``speed_slack_weight_*``). With
    ``body_rate_limit > 0`` six more rows bound ``phi_x_dot``, ``phi_y_dot`` and ``psi_dot`` to
    +/- that [rad/s] on a third slack ``s_k,2`` [rad/s], weighted by ``tilt_slack_weight_*``.

    Returns
    -------
    coef : (R, 10) array
    slack_coef : (R, S) array
        The slacks' coefficients (+1 or -1 on the row's slack), S = 2 slacks per stage (3 with
        the body-rate rows).
    lb, ub : (R,) arrays
    """
    tilt = np.radians(cfg.tilt_limit_deg)
    rate = cfg.body_rate_limit
    n_slack = 3 if rate > 0.0 else 2
    rows, slack_rows, lbs, ubs = [], [], [], []

    def pair(coef, bound, slack):
        rows.extend([coef, coef])
        for sign in (-1.0, 1.0):
            slack_rows.append(np.zeros(n_slack))
            slack_rows[-1][slack] = sign
        lbs.extend([-np.inf, -bound])
        ubs.extend([bound, np.inf])

    for angle in (2, 3):
        pair(np.eye(N_X)[angle], tilt, 0)
    v_face = (cfg.speed_limit - cfg.speed_margin) * np.cos(np.pi / 8.0)
    for dx, dy in SPEED_DIRECTIONS:
        coef = np.zeros(N_X)
        coef[5], coef[6] = dx, dy
        pair(coef, v_face, 1)
    if rate > 0.0:
        for index in (7, 8, 9):                     # phi_x_dot, phi_y_dot, psi_dot
            pair(np.eye(N_X)[index], rate, 2)
    return np.array(rows), np.array(slack_rows), np.array(lbs), np.array(ubs)


class OcpProblem:
    """The multiple-shooting NLP for one configuration (built once).

    Parameters
    ----------
    model : BallbotModel
    cfg : NmpcConfig
    terminal_weight : (10, 10) array
        Terminal cost matrix (the DARE solution).
    n_slots : int
        Obstacle slots (0 without CBF).
    """

    def __init__(self, model, cfg, terminal_weight: np.ndarray, n_slots: int):
        n = cfg.stages
        self.n, self.m = n, n_slots
        #: shooting intervals (N,) and node times (N + 1,) [s] after the problem's start
        self.dts = np.asarray(cfg.interval_lengths, dtype=float)
        self.node_times = np.asarray(cfg.node_times, dtype=float)
        self.model = model
        self.cbf_lambda = float(cfg.cbf_lambda)
        # d_hat's weight per stage (N,): 1 held, or decaying with disturbance_decay [s] (a
        # mismatch's residual depends on state and input; held for a whole horizon it is wrong)
        tau = cfg.disturbance_decay
        self.d_scale = (np.exp(-self.node_times[:-1] / tau) if tau > 0.0 else np.ones(n))

        # ---- one stage: x_{k+1} = F(x_k, u_k) over dt_k, and the CBF residuals ------------
        # composed in MX of four calls to the (SX) dynamics: differentiated twice (IPOPT's exact
        # Hessian) the calls keep the dynamics' derivatives once, where an SX stage expands the
        # whole RK4 chain (1.1 million instructions, 408 MB of C; tests/ipopt_nlp.py)
        xs = casadi.MX.sym("x", N_X)
        us = casadi.MX.sym("u", N_U)
        ds = casadi.MX.sym("d", N_Q)
        slots_s = casadi.MX.sym("slots", cbf.SLOT_SIZE * n_slots)
        tau_s = casadi.MX.sym("tau")
        dt = casadi.MX.sym("dt")
        zero_d = casadi.DM.zeros(N_Q)
        f = model.forward_dynamics

        def xdot(x):
            return f(x, us, zero_d) + casadi.vertcat(casadi.DM.zeros(N_Q), ds)

        k1 = xdot(xs)
        k2 = xdot(xs + dt / 2 * k1)
        k3 = xdot(xs + dt / 2 * k2)
        k4 = xdot(xs + dt * k3)
        x_next = xs + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        keep = casadi.exp(-self.cbf_lambda * dt)          # 1 - gamma over this interval
        cbf_res = []
        for i in range(n_slots):
            slot = slots_s[cbf.SLOT_SIZE * i:cbf.SLOT_SIZE * (i + 1)]
            h_now = cbf.barrier(xs[0:2], slot, tau_s)
            h_next = cbf.barrier(x_next[0:2], slot, tau_s + dt)
            cbf_res.append(h_next - keep * h_now)
        cbf_out = casadi.vertcat(*cbf_res) if cbf_res else casadi.MX(0, 1)
        self.stage = casadi.Function("nmpc_stage", [xs, us, ds, slots_s, tau_s, dt],
                                     [x_next, cbf_out])

        # ---- decision variables and parameters --------------------------------------------
        self.soft_coef, self.soft_slack_coef, soft_lb, soft_ub = soft_rows(cfg)
        self.n_soft, n_ss = self.soft_slack_coef.shape
        nw = N_X * (n + 1) + N_U * n + n_slots * n + n_ss * n
        w = casadi.MX.sym("w", nw)
        # parameters: x_0 (10), d_hat (5), the last command sent (3), X_ref (N+1, 10), slots
        self.i_d = slice(N_X, N_X + N_Q)
        self.i_u_prev = slice(self.i_d.stop, self.i_d.stop + N_U)
        self.i_x_ref = slice(self.i_u_prev.stop, self.i_u_prev.stop + N_X * (n + 1))
        self.i_slots = slice(self.i_x_ref.stop, None)
        p = casadi.MX.sym("p", self.i_x_ref.stop + cbf.SLOT_SIZE * n_slots)
        self.ix = np.arange(N_X * (n + 1)).reshape(n + 1, N_X)
        self.iu = N_X * (n + 1) + np.arange(N_U * n).reshape(n, N_U)
        self.i_s = N_X * (n + 1) + N_U * n + np.arange(n_slots * n).reshape(n, n_slots)
        self.i_t = N_X * (n + 1) + N_U * n + n_slots * n + np.arange(n_ss * n).reshape(n, n_ss)
        self.nw, self.np_ = nw, p.shape[0]
        X = casadi.reshape(w[:N_X * (n + 1)], N_X, n + 1)
        U = casadi.reshape(w[N_X * (n + 1):N_X * (n + 1) + N_U * n], N_U, n)
        S = casadi.reshape(w[N_X * (n + 1) + N_U * n:nw - n_ss * n], n_slots, n)
        ST = casadi.reshape(w[nw - n_ss * n:], n_ss, n)
        x0 = p[0:N_X]
        d = p[self.i_d]
        u_prev = p[self.i_u_prev]
        XR = casadi.reshape(p[self.i_x_ref], N_X, n + 1)
        slots = p[self.i_slots]
        taus = casadi.DM(self.node_times[:-1]).T
        mapped = self.stage.map(n)
        x_next_all, cbf_all = mapped(X[:, :n], U, casadi.mtimes(d, casadi.DM(self.d_scale).T),
                                     casadi.repmat(slots, 1, n), taus, casadi.DM(self.dts).T)
        g_parts = [X[:, 0] - x0, casadi.vec(X[:, 1:] - x_next_all)]
        if n_slots:
            g_parts.append(casadi.vec(cbf_all + S))
        # per stage k = 1..N the soft rows of x_{k+1}: tilt, then speed (see soft_rows)
        g_parts.append(casadi.vec(casadi.mtimes(casadi.DM(self.soft_coef), X[:, 1:])
                                  + casadi.mtimes(casadi.DM(self.soft_slack_coef), ST)))
        g = casadi.vertcat(*g_parts)
        n_eq = N_X * (n + 1)
        self.soft_lb = np.tile(soft_lb, n)
        self.soft_ub = np.tile(soft_ub, n)
        if self.dts[0] < self.dts[-1] - 1e-12:
            # a short first interval (one control period): the ESO's ripple on the estimate
            # moves its speed about as much as 20 ms of torque can, so its rows keep only half
            # of speed_margin (with the whole margin, or the limit itself, QPs failed in squeezes
            # and runs fell, 10 of 37 hard campaign runs with the whole margin; measured). Without
            # rows there the plan whipped the ball by 0.9 m/s within the 20 ms: the wheels
            # accelerate the ball directly while the body tilts back.
            speed = slice(4, 4 + 2 * len(SPEED_DIRECTIONS))
            scale = ((cfg.speed_limit - 0.5 * cfg.speed_margin)
                     / (cfg.speed_limit - cfg.speed_margin))
            self.soft_lb[speed] = soft_lb[speed] * scale
            self.soft_ub[speed] = soft_ub[speed] * scale
        self.lbg = np.concatenate([np.zeros(n_eq), np.zeros(n_slots * n), self.soft_lb])
        self.ubg = np.concatenate([np.zeros(n_eq), np.full(n_slots * n, np.inf), self.soft_ub])

        # ---- cost ------------------------------------------------------------------------
        wq = np.concatenate([cfg.weights_q, cfg.weights_qdot])
        wr = np.asarray(cfg.weights_u, dtype=float)
        e = X - XR
        dts = casadi.DM(self.dts).T                       # (1, N): a Riemann sum over the grid
        cost = casadi.sum2(dts * casadi.sum1(casadi.DM(wq) * e[:, :n] ** 2))
        cost += casadi.sum2(dts * casadi.sum1(casadi.DM(wr) * U ** 2))
        if cfg.torque_rate_weight > 0.0:
            cost += cfg.torque_rate_weight * casadi.sumsqr(U[:, 0] - u_prev)
        e_n = e[:, n]
        cost += casadi.bilin(casadi.DM(terminal_weight), e_n, e_n)
        if n_slots:
            cost += cfg.slack_weight_l1 * casadi.sum1(casadi.vec(S))
            cost += cfg.slack_weight_l2 * casadi.sumsqr(S)
        cost += cfg.tilt_slack_weight_l1 * casadi.sum2(ST[0, :])
        cost += cfg.tilt_slack_weight_l2 * casadi.sumsqr(ST[0, :])
        cost += cfg.speed_slack_weight_l1 * casadi.sum2(ST[1, :])
        cost += cfg.speed_slack_weight_l2 * casadi.sumsqr(ST[1, :])
        if n_ss > 2:
            cost += cfg.tilt_slack_weight_l1 * casadi.sum2(ST[2, :])
            cost += cfg.tilt_slack_weight_l2 * casadi.sumsqr(ST[2, :])

        # ---- simple bounds ---------------------------------------------------------------
        lbw = np.full(nw, -np.inf)
        ubw = np.full(nw, np.inf)
        lbw[self.iu] = -cfg.torque_limit
        ubw[self.iu] = cfg.torque_limit
        lbw[self.i_s] = 0.0
        lbw[self.i_t] = 0.0
        self.lbw, self.ubw = lbw, ubw

        self.w_sym, self.p_sym, self.f_sym, self.g_sym = w, p, cost, g
        self.cbf_rows = slice(n_eq, n_eq + n_slots * n)
        self.cost_fn = casadi.Function("nmpc_cost", [w, p], [cost])
        hess = casadi.hessian(cost, w)[0]
        self.hessian = casadi.Function("nmpc_hess", [w, p], [hess])(np.zeros(nw), np.zeros(self.np_))

    def soft_values(self, w) -> np.ndarray:
        """Numeric soft rows (R N,) in the order of ``g``: ``coef x_{k+1} + slack_coef s_k``."""
        w = np.asarray(w)
        x_next = w[self.ix[1:]]              # (N, 10)
        s = w[self.i_t]                      # (N, S)
        return (x_next @ self.soft_coef.T + s @ self.soft_slack_coef.T).ravel()

    def tilt_slacks(self, w) -> np.ndarray:
        """Tilt slacks (N,) [rad]."""
        return np.asarray(w)[self.i_t[:, 0]]

    def speed_slacks(self, w) -> np.ndarray:
        """Speed slacks (N,) [m/s]."""
        return np.asarray(w)[self.i_t[:, 1]]

    def pack(self, x0, d_hat, x_ref, slots, u_prev=None) -> np.ndarray:
        """Parameter vector from the estimate (10,), d_hat (5,), X_ref (N+1, 10), the slots
        and the last command sent ``u_prev`` (3,) [N m] (zero when None)."""
        u_prev = np.zeros(N_U) if u_prev is None else np.asarray(u_prev, dtype=float)
        return np.concatenate([x0, d_hat, u_prev, np.asarray(x_ref, dtype=float).ravel(), slots])

    def states(self, w) -> np.ndarray:
        """Predicted states (N+1, 10) of a primal vector."""
        return np.asarray(w)[self.ix]

    def inputs(self, w) -> np.ndarray:
        """Predicted inputs (N, 3)."""
        return np.asarray(w)[self.iu]

    def slacks(self, w) -> np.ndarray:
        """CBF slacks (N, M)."""
        return np.asarray(w)[self.i_s]


class IpoptSolver:
    """IPOPT on the full NLP (expanded to SX): the reference.

    Parameters
    ----------
    problem : OcpProblem
    cfg : NmpcConfig
        ``max_iter`` and ``ipopt_hessian`` (exact | limited-memory) are used.
    jit : bool
        Compile the NLP's functions (objective, constraints, derivatives) to C with CasADi's JIT
        before the first solve, instead of evaluating them in CasADi's virtual machine.
    warm_start : bool
        Start each solve from the previous solution's multipliers as well as from the shifted
        primal guess, with IPOPT's warm-start options (a small initial barrier parameter and
        bound push), as an MPC user of IPOPT at its best would.
    """

    name = "ipopt"

    def __init__(self, problem: OcpProblem, cfg, jit: bool = False, warm_start: bool = False):
        nlp = {"x": problem.w_sym, "p": problem.p_sym, "f": problem.f_sym, "g": problem.g_sym}
        ipopt = {"print_level": 0, "max_iter": cfg.max_iter, "tol": 1e-6, "sb": "yes",
                 "hessian_approximation": cfg.ipopt_hessian}
        if warm_start:
            ipopt.update({"warm_start_init_point": "yes", "mu_init": 1e-4,
                          "warm_start_bound_push": 1e-6, "warm_start_slack_bound_push": 1e-6,
                          "warm_start_mult_bound_push": 1e-6})
        opts = {"expand": True, "print_time": False, "ipopt": ipopt}
        self._jit_dir = None
        if jit:
            # CasADi writes its generated C and objects into jit_options.directory (default: the
            # working directory): keep them in a temporary one. -O0 keeps this per-process
            # build short; the bench compiles the same NLP once at -O1 and caches it
            # (tests/ipopt_nlp.py).
            self._jit_dir = tempfile.TemporaryDirectory(prefix="ballbot_ipopt_jit_")
            opts.update({"jit": True, "compiler": "shell",
                         "jit_name": "nmpc_ipopt",
                         "jit_options": {"flags": ["-O0"], "verbose": False,
                                         "directory": self._jit_dir.name + os.sep}})
        self.problem = problem
        self.solver = casadi.nlpsol("nmpc_ipopt", "ipopt", nlp, opts)
        self.warm_start = warm_start
        self.lam_x: np.ndarray | None = None
        self.lam_g: np.ndarray | None = None

    def solve(self, w0, p, first: bool) -> tuple[np.ndarray, bool, str, int]:
        pr = self.problem
        args = dict(x0=w0, p=p, lbx=pr.lbw, ubx=pr.ubw, lbg=pr.lbg, ubg=pr.ubg)
        if self.warm_start and not first and self.lam_x is not None:
            args.update(lam_x0=self.lam_x, lam_g0=self.lam_g)
        sol = self.solver(**args)
        stats = self.solver.stats()
        status = stats.get("return_status", "unknown")
        ok = bool(stats.get("success", False)) or status == "Solved_To_Acceptable_Level"
        if ok:
            self.lam_x = np.asarray(sol["lam_x"]).ravel()
            self.lam_g = np.asarray(sol["lam_g"]).ravel()
        return np.asarray(sol["x"]).ravel(), ok, status, int(stats.get("iter_count", 0))


def _rti(problem, cfg):
    """The RTI solver: the layout the QP plugin needs, and that plugin as its backend."""
    from ballbot_control.nmpc.qp_backend import STAGE_WISE_PLUGINS
    from ballbot_control.nmpc.rti import DenseLayout, RtiSolver
    from ballbot_control.nmpc.rti_staged import StageWiseLayout

    if cfg.qp_solver in STAGE_WISE_PLUGINS:
        if problem.m == 0:
            # without CBF rows hpipm stalled at its iteration limit on every QP (measured,
            # even at upright rest), so the no-CBF ablation solves its QP with piqp
            cfg = dataclasses.replace(cfg, qp_solver="piqp")
        else:
            return RtiSolver(problem, cfg, StageWiseLayout(problem))
    return RtiSolver(problem, cfg, DenseLayout(problem))


SOLVERS = {"ipopt": IpoptSolver, "sqp_rti": _rti}


def make_solver(problem: OcpProblem, cfg):
    """The solver object named by ``cfg.solver``."""
    return SOLVERS[cfg.solver](problem, cfg)


def timed(fn, *args):
    """``(fn(*args), wall seconds)``."""
    t0 = time.perf_counter()
    out = fn(*args)
    return out, time.perf_counter() - t0
