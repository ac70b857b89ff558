"""Real-time iterations (Gauss-Newton SQP) for the NMPC's multiple-shooting problem.

Pure (numpy + CasADi). Per control step, ``sqp_iterations`` (default 1) QPs are solved from the
shifted previous solution; the first step runs up to ``initial_sqp_iterations``.

Why it is fast
--------------
* The stage linearization is written out by hand as the forward sensitivity of RK4:
  ``S_1 = A(x)``, ``S_2 = A(x + dt/2 k_1)(I + dt/2 S_1)``, ... with ``A, B`` from one SX function
  of the continuous dynamics (``f``, ``df/dx``, ``df/du``, common subexpressions eliminated).
  Letting CasADi differentiate through four nested dynamics evaluations instead generated
  22 MB of C for one stage (measured); this way the compiled code holds the dynamics Jacobian
  once and is a few hundred kB.
* The stage function (next state, its Jacobians, CBF residuals and their gradients) is mapped
  over the horizon and compiled with :func:`ballbot_msgs_py.codegen_cache.compiled` (cached ``.so``).
* The cost is quadratic, so its Hessian is constant and exact; the QP Jacobian has a fixed
  sparsity (its nonzeros a CasADi expression of the stage sensitivities); the QP is solved by a
  CasADi conic plugin warm-started with the previous multipliers.
* One compiled call per iteration: the stage function, the Jacobian's nonzeros, the gradient
  and every bound (:meth:`QpLayout.qp_data_symbolic`) are one function of ``(w, p)`` whose
  outputs are exactly the plugin's inputs; both are called through CasADi's
  ``Function.buffer()`` on preallocated arrays
  (:class:`~ballbot_control.nmpc.qp_backend.BufferedQp`), so no argument or result is
  converted. Measured on the paper_static loop (``python -m tests.bench --only nmpc_qp``, CPU
  time of the step, N = 10, shared machine): 2.86 ms median before, 2.32 ms with the one call,
  1.82 ms with the buffers too; the torques agree with the plain path (``fused=False``: the
  separate stage function, QP data in numpy, plain plugin call) to 6e-11 N m (7e-9 at N = 20).

Two objects make the QP, and :class:`RtiSolver` only drives them: a *layout*
(:class:`QpLayout`: where each variable and row stands; :class:`DenseLayout` here, the
stage-wise :class:`~ballbot_control.nmpc.rti_staged.StageWiseLayout` for hpipm) and a *backend*
(:class:`~ballbot_control.nmpc.qp_backend.QpBackend`: the plugin, its options and its backup).
``qp_solver: hpipm`` (the default) takes the stage-wise layout; ``piqp``, ``osqp``, ``qpoases``
take the dense one (:func:`ballbot_control.nmpc.solvers.make_solver` chooses).
"""

from __future__ import annotations

import casadi
import numpy as np

from ballbot_control.nmpc import cbf
from ballbot_control.nmpc.qp_backend import BufferedQp, QpBackend
from ballbot_msgs_py.codegen_cache import compiled
from ballbot_sim.dynamics import N_Q, N_U, N_X


def stage_sensitivity(model, n_slots: int, cbf_lambda: float) -> casadi.Function:
    """``(x, u, d, slots, tau, dt) -> (x_next, A, B, c, C_x, C_u)`` for one RK4 stage of
    ``dt`` [s] starting ``tau`` [s] after the problem's start.

    ``x_next = F(x, u)`` (RK4 of ``f(x, u, 0) + [0; d]``), ``A = dF/dx`` (10, 10),
    ``B = dF/du`` (10, 3), ``c`` the CBF residuals (M,) with ``1 - gamma = exp(-cbf_lambda dt)``
    and their Jacobians (M, 10), (M, 3).
    """
    xs = casadi.SX.sym("x", N_X)
    us = casadi.SX.sym("u", N_U)
    ds = casadi.SX.sym("d", N_Q)
    f = model.forward_dynamics(xs, us, casadi.DM.zeros(N_Q)) + casadi.vertcat(
        casadi.DM.zeros(N_Q), ds)
    outs = casadi.cse([f, casadi.jacobian(f, xs), casadi.jacobian(f, us)])
    fjac = casadi.Function("ballbot_f_jac", [xs, us, ds], outs)

    x = casadi.MX.sym("x", N_X)
    u = casadi.MX.sym("u", N_U)
    d = casadi.MX.sym("d", N_Q)
    slots = casadi.MX.sym("slots", cbf.SLOT_SIZE * n_slots)
    tau = casadi.MX.sym("tau")
    dt = casadi.MX.sym("dt")
    keep = casadi.exp(-float(cbf_lambda) * dt)            # 1 - gamma over this interval
    eye = casadi.MX.eye(N_X)
    k1, a1, b1 = fjac(x, u, d)
    sx1, su1 = a1, b1
    k2, a2, b2 = fjac(x + dt / 2 * k1, u, d)
    sx2 = a2 @ (eye + dt / 2 * sx1)
    su2 = a2 @ (dt / 2 * su1) + b2
    k3, a3, b3 = fjac(x + dt / 2 * k2, u, d)
    sx3 = a3 @ (eye + dt / 2 * sx2)
    su3 = a3 @ (dt / 2 * su2) + b3
    k4, a4, b4 = fjac(x + dt * k3, u, d)
    sx4 = a4 @ (eye + dt * sx3)
    su4 = a4 @ (dt * su3) + b4
    x_next = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    a_d = eye + dt / 6 * (sx1 + 2 * sx2 + 2 * sx3 + sx4)
    b_d = dt / 6 * (su1 + 2 * su2 + 2 * su3 + su4)
    c_list, cx_list, cu_list = [], [], []
    for i in range(n_slots):
        slot = slots[cbf.SLOT_SIZE * i:cbf.SLOT_SIZE * (i + 1)]
        o_now = casadi.vertcat(slot[0] + slot[2] * tau, slot[1] + slot[3] * tau)
        o_next = casadi.vertcat(slot[0] + slot[2] * (tau + dt), slot[1] + slot[3] * (tau + dt))
        e_now = x[0:2] - o_now
        e_next = x_next[0:2] - o_next
        r2 = slot[4] * slot[4]
        c_list.append(casadi.sumsqr(e_next) - r2 - keep * (casadi.sumsqr(e_now) - r2))
        grad_now = casadi.vertcat(2 * e_now, casadi.MX.zeros(N_X - 2)).T
        cx_list.append(2 * e_next.T @ a_d[0:2, :] - keep * grad_now)
        cu_list.append(2 * e_next.T @ b_d[0:2, :])
    if n_slots:
        c, cx, cu = casadi.vertcat(*c_list), casadi.vertcat(*cx_list), casadi.vertcat(*cu_list)
    else:
        c, cx, cu = casadi.MX(0, 1), casadi.MX(0, N_X), casadi.MX(0, N_U)
    return casadi.Function("nmpc_stage_sens", [x, u, d, slots, tau, dt],
                           [x_next, a_d, b_d, c, cx, cu])


class QpLayout:
    """Where each QP variable and row stands: the part of the QP that the layouts differ in.

    Built once per problem. A layout provides the constraint Jacobian's sparsity
    (``a_sparsity``, ``n_g`` rows, ``n_w`` columns) and its nonzeros as a CasADi expression of
    the stage sensitivities (:meth:`jacobian_values`, compiled into the stage function), the
    constant Hessian (``hessian``), the QP data at an iterate (:meth:`qp_data`), the map of a
    QP step back to the problem's order (:meth:`to_problem_order`), and ``structure``: the
    per-stage sizes a structure-exploiting backend needs (None when there are none). The
    backend (:class:`~ballbot_control.nmpc.qp_backend.QpBackend`) solves whatever a layout
    poses; :class:`RtiSolver` drives both.
    """

    name = "layout"
    structure: dict | None = None
    #: where ``lbx``/``ubx`` fix the step of the initial state (a slice of the QP's variables),
    #: or None when the layout fixes it by constraint rows
    fixed_x0: slice | None = None

    def __init__(self, problem):
        pr = self.problem = problem
        self.n, self.m = pr.n, pr.m
        self._build_pattern()
        self.n_g, self.n_w = self.a_sparsity.size1(), pr.nw
        grad = casadi.gradient(pr.f_sym, pr.w_sym)
        self.grad = casadi.Function("nmpc_cost_grad", [pr.w_sym, pr.p_sym], [grad]).expand()
        self.hessian = self._hessian()

    def jacobian_values(self, a_d, b_d, cx, cu):
        """Nonzeros of the QP's constraint Jacobian (CSC order of ``a_sparsity``), symbolic."""
        return self._values(a_d, b_d, cx, cu, casadi)

    def qp_data(self, w, p, x0, xs, x_next, c):
        """``(g, lba, uba, lbx, ubx)`` of the QP in ``dw`` at the iterate ``w``, in the QP's order."""
        return self._qp_data(w, p, x0, xs, x_next, c)

    def qp_data_symbolic(self, w, p, x_next, c):
        """:meth:`qp_data` as CasADi expressions of ``w`` (nw,), ``p`` and the mapped stage outputs
        ``x_next`` (10, N), ``c`` (M, N): the same arithmetic, compiled with the stage function."""
        pr, n = self.problem, self.n
        states = casadi.reshape(w[:N_X * (n + 1)], N_X, n + 1)
        slacks = casadi.reshape(w[pr.i_s.ravel().tolist()], self.m, n)
        soft_slacks = casadi.reshape(w[pr.i_t.ravel().tolist()], pr.i_t.shape[1], n)
        soft_val = (casadi.mtimes(casadi.DM(pr.soft_coef), states[:, 1:])
                    + casadi.mtimes(casadi.DM(pr.soft_slack_coef), soft_slacks))   # (R, N)
        return self._qp_data_symbolic(w, p, states, x_next, c + slacks, soft_val)

    def to_problem_order(self, dw_qp: np.ndarray) -> np.ndarray:
        """A QP step in the problem's variable order."""
        return self._to_problem_order(dw_qp)


class DenseLayout(QpLayout):
    """The problem's own order: variables ``[X, U, S, T]``, rows ``[x_0, dynamics, CBF, tilt]``.

    Any conic plugin solves it (piqp, osqp, qpoases, ...); none sees a stage structure.
    """

    name = "dense"

    def _qp_data(self, w, p, x0, xs, x_next, c):
        """Gradient and bounds of the QP in ``dw`` at the iterate ``w``, in the QP's order."""
        pr, m = self.problem, self.m
        g = [xs[0] - x0, (xs[1:] - x_next.T).ravel()]
        if m:
            g.append((np.asarray(c).T + w[pr.i_s]).ravel())
        g.append(pr.soft_values(w))
        g = np.concatenate(g)
        return self.grad(w, p), pr.lbg - g, pr.ubg - g, pr.lbw - w, pr.ubw - w

    def _qp_data_symbolic(self, w, p, states, x_next, cbf_val, soft_val):
        pr = self.problem
        g = [states[:, 0] - p[0:N_X], casadi.vec(states[:, 1:] - x_next)]
        if self.m:
            g.append(casadi.vec(cbf_val))
        g = casadi.vertcat(*g, casadi.vec(soft_val))
        return (self.grad(w, p), casadi.DM(pr.lbg) - g, casadi.DM(pr.ubg) - g,
                casadi.DM(pr.lbw) - w, casadi.DM(pr.ubw) - w)

    def _to_problem_order(self, dw_qp: np.ndarray) -> np.ndarray:
        """The QP's step in the problem's variable order (the same order here)."""
        return dw_qp

    def _hessian(self) -> casadi.DM:
        """The QP's constant Hessian (the cost is quadratic), in the QP's variable order."""
        return casadi.DM(self.problem.hessian)

    def _build_pattern(self) -> None:
        """Row/column pattern of the constraint Jacobian, in the order :meth:`_values` fills."""
        pr, n, m = self.problem, self.n, self.m
        rows, cols = [], []

        def block(r0, c_idx, nr):
            r = np.repeat(r0 + np.arange(nr), len(c_idx))
            c = np.tile(c_idx, nr)
            rows.append(r)
            cols.append(c)

        rows.append(np.arange(N_X))
        cols.append(pr.ix[0])
        for k in range(n):                                   # x_{k+1} - A x_k - B u_k
            r0 = N_X * (k + 1)
            rows.append(r0 + np.arange(N_X))
            cols.append(pr.ix[k + 1])
            block(r0, pr.ix[k], N_X)
            block(r0, pr.iu[k], N_X)
        c0 = N_X * (n + 1)
        for k in range(n):                                   # C_x x_k + C_u u_k + s_k
            r0 = c0 + m * k
            block(r0, pr.ix[k], m)
            block(r0, pr.iu[k], m)
            rows.append(r0 + np.arange(m))
            cols.append(pr.i_s[k])
        t0 = c0 + m * n
        n_soft = pr.n_soft
        for k in range(n):                                   # soft rows of x_{k+1}
            r0 = t0 + n_soft * k
            for j in range(n_soft):
                nz = np.flatnonzero(pr.soft_coef[j])
                nzs = np.flatnonzero(pr.soft_slack_coef[j])
                rows.append(np.full(nz.size + nzs.size, r0 + j))
                cols.append(np.concatenate([pr.ix[k + 1, nz], pr.i_t[k, nzs]]))
        r = np.concatenate(rows).astype(np.int64)
        c = np.concatenate(cols).astype(np.int64)
        n_g = t0 + n_soft * n
        order = np.lexsort((r, c))                            # column-major (CSC) order
        col_counts = np.bincount(c, minlength=pr.nw)
        colind = np.concatenate([[0], np.cumsum(col_counts)]).astype(np.int64)
        self.a_sparsity = casadi.Sparsity(n_g, pr.nw, colind.tolist(), r[order].tolist())
        self.perm = order
        self.nnz = r.size

    def _values(self, a_d, b_d, cx, cu, lib):
        """Jacobian nonzeros (nnz,) in CSC order, as a CasADi expression of the mapped outputs.

        The mapped outputs are horizontal concatenations ``[M_0, M_1, ...]``; the pattern order
        of :meth:`_build_pattern` is, per stage, the blocks row by row.
        """
        n, m = self.n, self.m
        parts = [casadi.DM.ones(N_X)]
        for k in range(n):
            a_k = a_d[:, N_X * k:N_X * (k + 1)]
            b_k = b_d[:, N_U * k:N_U * (k + 1)]
            parts += [casadi.DM.ones(N_X), casadi.vec(-a_k.T), casadi.vec(-b_k.T)]
        for k in range(n):
            parts += [casadi.vec(cx[:, N_X * k:N_X * (k + 1)].T),
                      casadi.vec(cu[:, N_U * k:N_U * (k + 1)].T), casadi.DM.ones(m)]
        pr = self.problem
        soft = np.concatenate([np.append(c[np.flatnonzero(c)], sc[np.flatnonzero(sc)])
                               for c, sc in zip(pr.soft_coef, pr.soft_slack_coef)])
        parts.append(casadi.DM(np.tile(soft, n)))
        vals = casadi.vertcat(*parts)
        return vals[self.perm.tolist()]


class RtiSolver:
    """Gauss-Newton SQP with a fixed iteration count per step (real-time iterations).

    Parameters
    ----------
    problem : OcpProblem
        The multiple-shooting problem (:mod:`ballbot_control.nmpc.solvers`).
    cfg : NmpcConfig
        ``qp_solver`` (the backend's plugin), ``compile``, ``sqp_iterations``,
        ``initial_sqp_iterations``.
    layout : QpLayout, optional
        How the QP is laid out; default :class:`DenseLayout`.
    """

    name = "sqp_rti"

    def __init__(self, problem, cfg, layout: QpLayout | None = None, fused: bool = True):
        pr = self.problem = problem
        n, m = pr.n, pr.m
        self.n, self.m = n, m
        self.layout = layout if layout is not None else DenseLayout(problem)
        stage = stage_sensitivity(pr.model, m, pr.cbf_lambda)
        mapped = stage.map(n)
        grid = "x".join(str(int(round(v * 1e6))) for v in sorted(set(pr.dts.tolist())))
        name = f"nmpc_rti_{n}x{grid}us_{m}obs"
        taus = casadi.DM(pr.node_times[:-1]).T
        dts = casadi.DM(pr.dts).T
        self.h = self.layout.hessian
        self.backend = QpBackend(cfg.qp_solver, self.layout, cfg.hpipm_mode, cfg.hpipm_binding)
        self.iterations = cfg.sqp_iterations
        self.initial_iterations = cfg.initial_sqp_iterations
        self.lam_a = np.zeros(self.layout.n_g)
        self.lam_x = np.zeros(pr.nw)
        self.fused = fused
        self._prepared: tuple[np.ndarray, np.ndarray] | None = None
        if fused:
            # one compiled call emits exactly the QP's arrays, written into the QP's own input
            # buffers; the QP is then called on them (qp_backend.BufferedQp)
            w = casadi.MX.sym("w", pr.nw)
            p = casadi.MX.sym("p", pr.np_)
            states = casadi.reshape(w[:N_X * (n + 1)], N_X, n + 1)
            inputs = casadi.reshape(w[N_X * (n + 1):N_X * (n + 1) + N_U * n], N_U, n)
            d = p[pr.i_d]
            slots = p[pr.i_slots]
            x_next, a_d, b_d, c, cx, cu = mapped(
                states[:, :n], inputs, casadi.mtimes(d, casadi.DM(pr.d_scale).T),
                casadi.repmat(slots, 1, n), taus, dts)
            a_nz = self.layout.jacobian_values(a_d, b_d, cx, cu)
            outs = [a_nz, *self.layout.qp_data_symbolic(w, p, x_next, c)]
            fn = casadi.Function(f"{name}_{self.layout.name}_qp", [w, p],
                                 [casadi.densify(out) for out in outs])
            self.qp_function = compiled(fn, enabled=cfg.compile)
            self.buffered = BufferedQp(self.backend, self.layout, self.qp_function)
            return
        xm = casadi.MX.sym("X", N_X, n)
        um = casadi.MX.sym("U", N_U, n)
        dm = casadi.MX.sym("d", N_Q)
        sm = casadi.MX.sym("slots", cbf.SLOT_SIZE * m)
        x_next, a_d, b_d, c, cx, cu = mapped(xm, um, casadi.mtimes(dm, casadi.DM(pr.d_scale).T),
                                             casadi.repmat(sm, 1, n), taus, dts)
        a_qp = casadi.MX(self.layout.a_sparsity, self.layout.jacobian_values(a_d, b_d, cx, cu))
        fn = casadi.Function(name, [xm, um, dm, sm], [x_next, c, a_qp])
        self.stages = compiled(fn, enabled=cfg.compile)

    @property
    def backup_solves(self) -> int:
        """QPs the backend's backup solved (0 without a backup)."""
        return self.backend.backup_solves

    def solve(self, w0, p, first: bool):
        """``iters`` Gauss-Newton steps from ``w0``; returns ``(w, ok, status, iterations)``."""
        if self.fused:
            self.buffered.set_parameters(p)
        iters = self.initial_iterations if first else self.iterations
        return self._iterate(np.array(w0, dtype=float), p, iters, first, None)

    @property
    def can_prepare(self) -> bool:
        """Whether the QP can be prepared before the initial state is known: the compiled data
        call, on a layout that fixes ``x_0`` by simple bounds (the stage-wise one)."""
        return self.fused and self.layout.fixed_x0 is not None and self.iterations > 0

    def prepare(self, w0, p) -> None:
        """Preparation phase of a real-time iteration: the QP data at the guess ``w0`` with the
        parameters ``p``, computed before the initial state is known (``p``'s initial state is
        the guess's own, ``w0``'s ``x_0``). :meth:`feedback` then solves it for the real one."""
        if not self.can_prepare:
            raise ValueError("this solver cannot prepare its QP (needs the compiled data call "
                             "on the stage-wise layout and sqp_iterations >= 1)")
        self._prepared = (np.array(w0, dtype=float), np.array(p, dtype=float))
        self.buffered.set_parameters(self._prepared[1])
        self.buffered.prepare(self._prepared[0])

    def feedback(self, x0):
        """Feedback phase: the prepared QP for the initial state ``x0`` (10,), i.e. with the
        step ``dx_0 = x0 - x_0`` fixed, then the remaining ``sqp_iterations - 1`` iterations as
        :meth:`solve` runs them. Returns ``(w, ok, status, iterations)``."""
        if self._prepared is None:
            raise ValueError("feedback() without a prepared QP")
        w0, p = self._prepared
        self._prepared = None
        x0 = np.asarray(x0, dtype=float).reshape(N_X)
        dx0 = x0 - w0[self.problem.ix[0]]
        first_qp = self.buffered.feedback(self.layout.fixed_x0, dx0)
        if self.iterations > 1:        # the later iterations fix x_0 at the real state
            p = p.copy()
            p[0:N_X] = x0
            self.buffered.set_parameters(p)
        return self._iterate(w0, p, self.iterations, False, first_qp)

    def _iterate(self, w, p, iters, first, first_qp):
        """Gauss-Newton steps from ``w``; ``first_qp``: the first QP's answer, already solved."""
        ok, status = iters > 0, "no iterations" if iters <= 0 else "ok"
        done = 0
        for _ in range(iters):
            if first_qp is not None:
                (sol_x, lam_a, lam_x, stats), first_qp = first_qp, None
            elif self.fused:
                sol_x, lam_a, lam_x, stats = self.buffered.solve(w)
            else:
                sol_x, lam_a, lam_x, stats = self._reference_qp(w, p)
            dw = self.layout.to_problem_order(sol_x)
            done += 1
            if not stats.get("success", False) or not np.isfinite(dw).all():
                ok, status = False, f"qp failed: {stats.get('return_status', 'unknown')}"
                break
            w = w + dw
            self.lam_a, self.lam_x = lam_a.copy(), lam_x.copy()
            if self.fused:
                self.buffered.warm_start(self.lam_a, self.lam_x)
            if first and np.max(np.abs(dw)) < 1e-7:
                break
        return w, ok, status, done

    def _reference_qp(self, w, p):
        """The QP at ``w`` through the separate stage function, numpy QP data and a plain call."""
        pr, n = self.problem, self.n
        x0 = p[0:N_X]
        d = p[pr.i_d]
        slots = p[pr.i_slots]
        xs = w[pr.ix]                       # (N+1, 10)
        us = w[pr.iu]                       # (N, 3)
        x_next, c, a = self.stages(xs[:n].T, us.T, d, slots)
        grad, lba, uba, lbx, ubx = self.layout.qp_data(w, p, x0, xs, np.asarray(x_next), c)
        sol, stats = self.backend.solve(dict(
            h=self.h, g=grad, a=a, lba=lba, uba=uba, lbx=lbx, ubx=ubx,
            x0=np.zeros(pr.nw), lam_a0=self.lam_a, lam_x0=self.lam_x))
        return (np.asarray(sol["x"]).ravel(), np.asarray(sol["lam_a"]).ravel(),
                np.asarray(sol["lam_x"]).ravel(), stats)
