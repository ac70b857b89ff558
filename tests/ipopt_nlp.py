"""IPOPT at its best for the NMPC benchmark: the same NLP, compiled once and cached on disk.

:class:`~ballbot_control.nmpc.solvers.OcpProblem` writes each shooting stage as one SX function
(four nested dynamics evaluations of RK4, expanded). Differentiated twice, that stage is
1.1 million SX instructions: IPOPT's exact Hessian of the Lagrangian became 408 MB of C
(``expand=True``; 65 MB without), which the compiler did not finish in 15 minutes here.

:class:`CompiledIpopt` poses the same problem, the same ``w``, ``p``, cost, bounds and rows in
the same order, with the stage composed in MX of four calls to the continuous dynamics
``model.forward_dynamics`` (an SX function). CasADi's algorithmic differentiation then works
through the calls, so the Hessian's code holds the dynamics' second derivatives once instead of
the whole RK4 chain's. All of IPOPT's functions (``nlp_f, nlp_g, nlp_grad_f, nlp_jac_g`` and,
for the exact Hessian, ``nlp_hess_l``) are generated as one C file (19 MB with the exact Hessian,
6.5 MB without), compiled with ``-O1`` (about 2.5 and 0.4 minutes here; ``-O2`` took 2 minutes
for the smaller file alone) into ``<cache>/nmpc_ipopt_<hessian>_<hash>.so`` (the cache of
:mod:`ballbot_msgs_py.codegen_cache`; the hash covers the generated code, the flags and CasADi's
version, so a changed problem is rebuilt) and loaded by ``casadi.nlpsol`` from that file.
:func:`check_same_nlp` compares the two formulations' rows at random points (the cost is the
problem's own expression).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import tempfile
from pathlib import Path

import casadi
import numpy as np

from ballbot_control.nmpc import cbf
from ballbot_control.nmpc.solvers import IpoptSolver
from ballbot_msgs_py import codegen_cache
from ballbot_sim.dynamics import N_Q, N_U, N_X

#: compiler flags (part of the cache key)
FLAGS = ("-O1",)


def composed_stage(problem) -> casadi.Function:
    """``(x, u, d, slots, tau) -> (x_next, cbf)``, :attr:`OcpProblem.stage` composed in MX."""
    pr = problem
    dt, gamma, f = pr.dt, pr.gamma, pr.model.forward_dynamics
    x = casadi.MX.sym("x", N_X)
    u = casadi.MX.sym("u", N_U)
    d = casadi.MX.sym("d", N_Q)
    slots = casadi.MX.sym("slots", cbf.SLOT_SIZE * pr.m)
    tau = casadi.MX.sym("tau")
    zero_d = casadi.DM.zeros(N_Q)

    def xdot(z):
        return f(z, u, zero_d) + casadi.vertcat(casadi.DM.zeros(N_Q), d)

    k1 = xdot(x)
    k2 = xdot(x + dt / 2 * k1)
    k3 = xdot(x + dt / 2 * k2)
    k4 = xdot(x + dt * k3)
    x_next = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    res = []
    for i in range(pr.m):
        slot = slots[cbf.SLOT_SIZE * i:cbf.SLOT_SIZE * (i + 1)]
        res.append(cbf.barrier(x_next[0:2], slot, tau + dt)
                   - (1.0 - gamma) * cbf.barrier(x[0:2], slot, tau))
    out = casadi.vertcat(*res) if res else casadi.MX(0, 1)
    return casadi.Function("nmpc_stage_mx", [x, u, d, slots, tau], [x_next, out])


def composed_rows(problem) -> casadi.MX:
    """The NLP's rows ``g(w, p)`` in :class:`OcpProblem`'s order, with :func:`composed_stage`."""
    pr = problem
    n, w, p = pr.n, pr.w_sym, pr.p_sym
    X = casadi.reshape(w[:N_X * (n + 1)], N_X, n + 1)
    U = casadi.reshape(w[N_X * (n + 1):N_X * (n + 1) + N_U * n], N_U, n)
    S = casadi.reshape(w[pr.i_s.ravel().tolist()], pr.m, n) if pr.m else None
    ST = casadi.reshape(w[N_X * (n + 1) + N_U * n + pr.m * n:], pr.soft_slack_coef.shape[1], n)
    o = N_X + N_Q
    d, slots = p[N_X:o], p[o + N_X * (n + 1):]
    x_next, c = composed_stage(pr).map(n)(
        X[:, :n], U, casadi.mtimes(d, casadi.DM(pr.d_scale).T), casadi.repmat(slots, 1, n),
        casadi.DM(np.arange(n) * pr.dt).T)
    parts = [X[:, 0] - p[0:N_X], casadi.vec(X[:, 1:] - x_next)]
    if pr.m:
        parts.append(casadi.vec(c + S))
    parts.append(casadi.vec(casadi.mtimes(casadi.DM(pr.soft_coef), X[:, 1:])
                            + casadi.mtimes(casadi.DM(pr.soft_slack_coef), ST)))
    return casadi.vertcat(*parts)


def check_same_nlp(problem, g_mx: casadi.MX, points: int = 5, seed: int = 0) -> float:
    """Largest ``|g_composed - g_problem|`` over random ``(w, p)``: the two are one problem."""
    pr = problem
    both = casadi.Function("both", [pr.w_sym, pr.p_sym], [g_mx - pr.g_sym])
    rng = np.random.default_rng(seed)
    worst = 0.0
    for _ in range(points):
        w = 0.2 * rng.standard_normal(pr.nw)
        p = 0.2 * rng.standard_normal(pr.np_)
        worst = max(worst, float(np.max(np.abs(np.asarray(both(w, p))))))
    return worst


def _build(solver: casadi.Function, name: str) -> tuple[Path, bool]:
    """Generate ``solver``'s functions as C and compile them unless cached: ``(.so path,
    whether it was compiled now)``."""
    with tempfile.TemporaryDirectory() as tmp:
        cwd = os.getcwd()
        os.chdir(tmp)
        try:
            solver.generate_dependencies(f"{name}.c")
        finally:
            os.chdir(cwd)
        source = Path(tmp, f"{name}.c")
        digest = hashlib.sha256(source.read_bytes() + " ".join(FLAGS).encode()
                                + casadi.__version__.encode()).hexdigest()[:16]
        target = codegen_cache.cache_dir() / f"{name}_{digest}.so"
        built = not target.exists()
        if built:
            compiler = shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")
            if compiler is None:
                raise RuntimeError("no C compiler for the IPOPT baseline")
            error = codegen_cache._compile(compiler, FLAGS, source, target, name)
            if error:
                raise RuntimeError(f"compiling {name} failed: {error}")
    return target, built


class CompiledIpopt(IpoptSolver):
    """:class:`IpoptSolver` (its ``solve``, warm start and options) on the compiled, composed
    NLP of ``ctrl``'s problem (see the module docstring)."""

    def __init__(self, ctrl, hessian: str, warm_start: bool):
        # IpoptSolver.__init__ is not called: it would build (expand) the package's own NLP,
        # 10 s here, only to be replaced; solve() needs just the attributes set below
        pr, cfg = ctrl.problem, ctrl.config
        self.problem, self.warm_start, self._jit_dir = pr, warm_start, None
        self.lam_x = self.lam_g = None
        ipopt = {"print_level": 0, "max_iter": cfg.max_iter, "tol": 1e-6, "sb": "yes",
                 "hessian_approximation": hessian}
        if warm_start:   # as IpoptSolver(warm_start=True)
            ipopt.update({"warm_start_init_point": "yes", "mu_init": 1e-4,
                          "warm_start_bound_push": 1e-6, "warm_start_slack_bound_push": 1e-6,
                          "warm_start_mult_bound_push": 1e-6})
        g = composed_rows(pr)
        self.mismatch = check_same_nlp(pr, g)
        nlp = {"x": pr.w_sym, "p": pr.p_sym, "f": pr.f_sym, "g": g}
        name = f"nmpc_ipopt_{'exact' if hessian == 'exact' else 'lbfgs'}_{pr.n}x{pr.m}"
        symbolic = casadi.nlpsol(name, "ipopt", nlp, {"ipopt": ipopt})
        self.path, self.built = _build(symbolic, name)
        self.solver = casadi.nlpsol(name, "ipopt", str(self.path),
                                    {"print_time": False, "ipopt": ipopt})
