"""IPOPT at its best for the NMPC benchmark: the same NLP, compiled once and cached on disk.

:class:`~ballbot_control.nmpc.solvers.OcpProblem` writes each shooting stage as one SX function
(four nested dynamics evaluations of RK4, expanded). Differentiated twice, that stage is
1.1 million SX instructions: IPOPT's exact Hessian of the Lagrangian became 408 MB of C
(``expand=True``; 65 MB without), which the compiler did not finish in 15 minutes here.

:class:`CompiledIpopt` solves the problem's own NLP without ``expand``: OcpProblem composes its
stage in MX of four calls to the continuous dynamics ``model.forward_dynamics`` (an SX
function), so CasADi's algorithmic differentiation works through the calls and the Hessian's
code holds the dynamics' second derivatives once instead of the whole RK4 chain's. All of IPOPT's functions (``nlp_f, nlp_g, nlp_grad_f, nlp_jac_g`` and,
for the exact Hessian, ``nlp_hess_l``) are generated as one C file (19 MB with the exact Hessian,
6.5 MB without), compiled with ``-O1`` (about 2.5 and 0.4 minutes here; ``-O2`` took 2 minutes
for the smaller file alone) into ``<cache>/nmpc_ipopt_<hessian>_<hash>.so`` (the cache of
:mod:`ballbot_msgs_py.codegen_cache`; the hash covers the generated code, the flags and CasADi's
version, so a changed problem is rebuilt) and loaded by ``casadi.nlpsol`` from that file.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import tempfile
from pathlib import Path

import casadi

from ballbot_control.nmpc.solvers import IpoptSolver
from ballbot_msgs_py import codegen_cache

#: compiler flags (part of the cache key)
FLAGS = ("-O1",)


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
        nlp = {"x": pr.w_sym, "p": pr.p_sym, "f": pr.f_sym, "g": pr.g_sym}
        name = f"nmpc_ipopt_{'exact' if hessian == 'exact' else 'lbfgs'}_{pr.n}x{pr.m}"
        symbolic = casadi.nlpsol(name, "ipopt", nlp, {"ipopt": ipopt})
        self.path, self.built = _build(symbolic, name)
        self.solver = casadi.nlpsol(name, "ipopt", str(self.path),
                                    {"print_time": False, "ipopt": ipopt})
