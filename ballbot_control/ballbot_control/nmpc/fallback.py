"""The NMPC's safety net: discrete LQR design and the fallback sequence.

Pure (numpy + scipy + CasADi). On a failed or late solve the controller uses, in order:

1. the **shifted previous solution**: the input the last good solve planned for the current
   time (``u_j`` of the interval ``[t_j, t_{j+1})`` holding ``t - t_solved``), for at most
   :data:`SHIFTED_PLAN_MAX_S` after that solve;
2. a **stabilizing LQR** about upright that holds balance and brakes: it regulates velocity and
   tilt to zero and the position to the point latched when the LQR took over.

Every command is finite and within the torque bounds (non-finite input state -> zero torque).
"""

from __future__ import annotations

import casadi
import numpy as np
import scipy.linalg

from ballbot_sim.dynamics import N_U, N_X

#: s; how long a plan is replayed open loop before the LQR takes over. The ballbot is unstable
#: (tilt time constant about 0.2 s): a whole 1 s horizon replayed from a 3 deg start left the
#: LQR a state it could not catch (646 deg, measured), 0.2 s of replay stays within its reach
SHIFTED_PLAN_MAX_S = 0.2


def discrete_linearization(model, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Jacobians (A_d (10, 10), B_d (10, 3)) of one RK4 step of ``dt`` [s] about upright rest.

    This is the discretization the NMPC's shooting constraints use, so an unconstrained NMPC
    with the DARE terminal cost reproduces exactly this LQR near upright.
    """
    x = casadi.SX.sym("x", N_X)
    u = casadi.SX.sym("u", N_U)
    xn = model.rk4_function(x, u, casadi.DM.zeros(5), dt)
    jac = casadi.Function("rk4_jac", [x, u], [casadi.jacobian(xn, x), casadi.jacobian(xn, u)])
    a, b = jac(np.zeros(N_X), np.zeros(N_U))
    return np.asarray(a), np.asarray(b)


def dlqr(a: np.ndarray, b: np.ndarray, q: np.ndarray, r: np.ndarray) -> tuple[np.ndarray,
                                                                               np.ndarray]:
    """Discrete LQR: (K (3, 10), P (10, 10)) with ``u = -K x`` and ``P`` the DARE solution."""
    p = scipy.linalg.solve_discrete_are(a, b, q, r)
    k = np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a)
    return k, 0.5 * (p + p.T)


class Fallback:
    """Shifted-solution and LQR fallback, with counters.

    Parameters
    ----------
    k_lqr : (3, 10) array
        LQR gain for the control period.
    node_times : (N + 1,) array
        Shooting node times of the stored plans after their start [s].
    torque_limit : float
        |u_i| bound [N m].
    """

    def __init__(self, k_lqr: np.ndarray, node_times, torque_limit: float):
        self.k_lqr = np.asarray(k_lqr, dtype=float)
        self.node_times = np.asarray(node_times, dtype=float).reshape(-1)
        self.torque_limit = float(torque_limit)
        self.plan: np.ndarray | None = None   # (N, 3) inputs of the last good solve
        self.plan_t_ns = 0
        self.hold: np.ndarray | None = None   # latched LQR set point (10,)
        self.count_shifted = 0
        self.count_lqr = 0

    @property
    def count(self) -> int:
        """All fallbacks so far."""
        return self.count_shifted + self.count_lqr

    def accept(self, inputs: np.ndarray, t_ns: int) -> None:
        """Store the inputs (N, 3) of a good solve at ``t_ns``; leaves LQR mode."""
        self.plan = np.array(inputs, dtype=float)
        self.plan_t_ns = int(t_ns)
        self.hold = None

    def clip(self, u) -> np.ndarray:
        """Finite torques within the bounds (non-finite entries -> 0)."""
        u = np.asarray(u, dtype=float).reshape(N_U).copy()
        u[~np.isfinite(u)] = 0.0
        return u.clip(-self.torque_limit, self.torque_limit)   # the method: no np.clip wrapper

    def command(self, x: np.ndarray, t_ns: int) -> tuple[np.ndarray, str]:
        """The fallback torque (3,) at state ``x`` and time ``t_ns``, and which kind was used."""
        if self.plan is not None:
            elapsed = (t_ns - self.plan_t_ns) * 1e-9
            j = int(np.searchsorted(self.node_times, elapsed + 1e-9, side="right")) - 1
            if 0 <= j < self.plan.shape[0] and elapsed < SHIFTED_PLAN_MAX_S - 1e-9:
                self.count_shifted += 1
                return self.clip(self.plan[j]), "shifted"
        self.count_lqr += 1
        return self.lqr(x), "lqr"

    def lqr(self, x) -> np.ndarray:
        """Balance-and-brake LQR torque (3,) at state ``x`` (10,)."""
        x = np.asarray(x, dtype=float).reshape(N_X)
        if not np.isfinite(x).all():
            return np.zeros(N_U)
        if self.hold is None:
            self.hold = np.zeros(N_X)
            self.hold[0:2] = x[0:2]
            self.hold[4] = x[4]
        return self.clip(-self.k_lqr @ (x - self.hold))
