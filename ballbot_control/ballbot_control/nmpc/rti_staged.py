"""The stage-wise QP layout, for the structure-exploiting QP solver hpipm.

Pure (numpy + CasADi). Same problem, same Gauss-Newton step (:class:`~ballbot_control.nmpc.rti.RtiSolver`
drives either layout); only the QP is laid out the way CasADi's ``hpipm`` (and ``fatrop``)
conic interfaces require (their docs):

* variables ``[x_0, v_0, x_1, v_1, ..., x_N]`` with ``v_k = (u_k, s_k, t_k)``: torques, CBF
  slacks and the soft-row slacks (tilt, speed) of stage k;
* rows ``[gap_0, con_0, gap_1, con_1, ...]``: ``gap_k = A_k dx_k + B_k du_k - dx_{k+1}`` and
  ``con_k`` the CBF rows of stage k followed by the four soft tilt rows of ``x_{k+1}``;
* ``x_0`` is fixed by equal simple bounds instead of the ten ``x_0 - x0`` rows.

The tilt rows of the problem bound ``x_{k+1}`` with the slack ``t_k``, which couples two stages.
In the QP the linearized dynamics hold exactly, ``dx_{k+1} = A_k dx_k + B_k du_k - gap_k``, so each
such row is rewritten on stage k: ``A_k[phi] dx_k + B_k[phi] du_k +/- dt_k``, bounds shifted by
``gap_k[phi]``. The QP is the same QP; only its layout differs (piqp on this layout gives the
default layout's torques to 1e-11; ``tests/test_nmpc.py`` checks hpipm against piqp).

Measured (``tests/bench_nmpc.py``): hpipm takes the closed-loop step from 3.8 to 2.6 ms median.
CasADi's ``fatrop`` conic on the same layout failed every QP (about 260 ms each), so it is not
offered.
"""

from __future__ import annotations

import casadi
import numpy as np

from ballbot_control.nmpc.rti import N_U, N_X, QpLayout



class StageWiseLayout(QpLayout):
    """The QP posed stage by stage (``qp_solver: hpipm``); ``structure`` holds the stage sizes."""

    name = "stage_wise"
    fixed_x0 = slice(0, N_X)

    def _build_pattern(self) -> None:
        pr, n, m = self.problem, self.n, self.m
        nv = N_U + m + pr.i_t.shape[1]
        order = []
        for k in range(n):
            order += [pr.ix[k], pr.iu[k], pr.i_s[k], pr.i_t[k]]
        order.append(pr.ix[n])
        self.var_order = np.concatenate(order).astype(np.int64)
        self.var_pos = np.empty_like(self.var_order)
        self.var_pos[self.var_order] = np.arange(self.var_order.size)
        xcol = lambda k: self.var_pos[pr.ix[k]]          # noqa: E731 - QP columns of x_k
        ucol = lambda k: self.var_pos[pr.iu[k]]          # noqa: E731
        rows, cols = [], []

        def block(r0, c_idx, nr):
            rows.append(np.repeat(r0 + np.arange(nr), len(c_idx)))
            cols.append(np.tile(c_idx, nr))

        self.gap_rows, self.cbf_rows_qp, self.tilt_rows_qp = [], [], []
        r0 = 0
        for k in range(n):
            gap = r0 + np.arange(N_X)                     # A_k dx_k + B_k du_k - dx_{k+1}
            block(r0, xcol(k), N_X)
            block(r0, ucol(k), N_X)
            rows.append(gap)
            cols.append(xcol(k + 1))
            r1 = r0 + N_X                                 # C_x dx_k + C_u du_k + ds_k
            block(r1, xcol(k), m)
            block(r1, ucol(k), m)
            rows.append(r1 + np.arange(m))
            cols.append(self.var_pos[pr.i_s[k]])
            r2 = r1 + m                                   # coef (A_k dx_k + B_k du_k) +/- dt_k
            for j in range(pr.n_soft):
                block(r2 + j, xcol(k), 1)
                block(r2 + j, ucol(k), 1)
                nzs = np.flatnonzero(pr.soft_slack_coef[j])
                rows.append(np.full(nzs.size, r2 + j))
                cols.append(self.var_pos[pr.i_t[k, nzs]])
            self.gap_rows.append(gap)
            self.cbf_rows_qp.append(r1 + np.arange(m))
            self.tilt_rows_qp.append(r2 + np.arange(pr.n_soft))
            r0 = r2 + pr.n_soft
        r = np.concatenate(rows).astype(np.int64)
        c = np.concatenate(cols).astype(np.int64)
        csc = np.lexsort((r, c))
        col_counts = np.bincount(c, minlength=pr.nw)
        colind = np.concatenate([[0], np.cumsum(col_counts)]).astype(np.int64)
        self.a_sparsity = casadi.Sparsity(r0, pr.nw, colind.tolist(), r[csc].tolist())
        self.perm = csc
        self.nnz = r.size
        self.gap_rows = np.concatenate(self.gap_rows)
        self.cbf_rows_qp = np.concatenate(self.cbf_rows_qp).astype(np.int64)
        self.tilt_rows_qp = np.concatenate(self.tilt_rows_qp)
        self.structure = {"N": n, "nx": [N_X] * (n + 1), "nu": [nv] * n + [0],
                          "ng": [m + pr.n_soft] * n + [0]}

    def _values(self, a_d, b_d, cx, cu, lib):
        n, m = self.n, self.m
        parts = []
        for k in range(n):
            a_k = a_d[:, N_X * k:N_X * (k + 1)]
            b_k = b_d[:, N_U * k:N_U * (k + 1)]
            parts += [casadi.vec(a_k.T), casadi.vec(b_k.T), -casadi.DM.ones(N_X)]
            parts += [casadi.vec(cx[:, N_X * k:N_X * (k + 1)].T),
                      casadi.vec(cu[:, N_U * k:N_U * (k + 1)].T), casadi.DM.ones(m)]
            coef = casadi.DM(self.problem.soft_coef)
            soft_a, soft_b = coef @ a_k, coef @ b_k
            for j, slack_coef in enumerate(self.problem.soft_slack_coef):
                parts += [soft_a[j, :].T, soft_b[j, :].T,
                          casadi.DM(slack_coef[np.flatnonzero(slack_coef)])]
        return casadi.vertcat(*parts)[self.perm.tolist()]

    def _hessian(self) -> casadi.DM:
        hess = np.asarray(casadi.DM(self.problem.hessian).full())
        return casadi.sparsify(casadi.DM(hess[np.ix_(self.var_order, self.var_order)]))

    def _qp_data(self, w, p, x0, xs, x_next, c):
        pr, n, m = self.problem, self.n, self.m
        gap = xs[1:] - x_next.T                                    # (N, 10): x_{k+1} - F_k
        lba = np.empty(self.n_g)
        uba = np.empty(self.n_g)
        lba[self.gap_rows] = uba[self.gap_rows] = gap.ravel()
        if m:
            cbf_val = (np.asarray(c).T + w[pr.i_s]).ravel()        # (N m,), stage-major
            lba[self.cbf_rows_qp] = -cbf_val
            uba[self.cbf_rows_qp] = np.inf
        r = pr.n_soft
        soft_val = pr.soft_values(w).reshape(n, r)
        shift = gap @ pr.soft_coef.T                               # dx_{k+1} = ... - gap_k
        lba[self.tilt_rows_qp] = (pr.soft_lb.reshape(n, r) - soft_val + shift).ravel()
        uba[self.tilt_rows_qp] = (pr.soft_ub.reshape(n, r) - soft_val + shift).ravel()
        vo = self.var_order
        lbx = (pr.lbw - w)[vo]
        ubx = (pr.ubw - w)[vo]
        lbx[:N_X] = ubx[:N_X] = x0 - xs[0]                         # x_0 is fixed
        grad = np.asarray(self.grad(w, p)).ravel()[vo]
        return grad, lba, uba, lbx, ubx

    def _qp_data_symbolic(self, w, p, states, x_next, cbf_val, soft_val):
        pr, n, m, r = self.problem, self.n, self.m, self.problem.n_soft
        gap = states[:, 1:] - x_next                               # (10, N)
        shift = casadi.mtimes(casadi.DM(pr.soft_coef), gap)        # (R, N)
        soft_lb = casadi.DM(pr.soft_lb.reshape(n, r).T) - soft_val + shift
        soft_ub = casadi.DM(pr.soft_ub.reshape(n, r).T) - soft_val + shift
        lba = casadi.vec(casadi.vertcat(gap, -cbf_val, soft_lb))    # rows stage by stage
        uba = casadi.vec(casadi.vertcat(gap, casadi.DM.inf(m, n), soft_ub))
        vo = self.var_order[N_X:].tolist()                         # x_0 is fixed
        fixed = p[0:N_X] - states[:, 0]
        lbx = casadi.vertcat(fixed, (casadi.DM(pr.lbw) - w)[vo])
        ubx = casadi.vertcat(fixed, (casadi.DM(pr.ubw) - w)[vo])
        return self.grad(w, p)[self.var_order.tolist()], lba, uba, lbx, ubx

    def _to_problem_order(self, dw_qp: np.ndarray) -> np.ndarray:
        return dw_qp[self.var_pos]
