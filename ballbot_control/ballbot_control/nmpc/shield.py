"""The backup shield: a command goes out only if the robot can still brake clear after it.

Pure (numpy + CasADi). Every control period the NMPC's first torque is checked on the nominal
model before it is sent: apply it for one period, then hand over to the balance-and-brake LQR
(:mod:`ballbot_control.nmpc.fallback`) that holds the point reached, and roll that out for
``shield_horizon`` seconds against every known obstacle moving at constant velocity (all of
them, not only the CBF's relevant few). The command is *safe* when the rollout's surface gap,
robot radius included, stays at or above ``shield_margin`` throughout.

:meth:`BackupShield.gate` decides, in this order:

1. a safe NMPC command goes out (and any latched backup is released);
2. otherwise the backup: the LQR towards the hold point latched at the first refusal, if its own
   rollout from the current state is safe, or if the NMPC command's rollout hits a *static*
   obstacle and the backup's keeps more room from the static ones (a robot at rest is never
   hit by a static obstacle, so braking is the sure way out from them);
3. otherwise the NMPC command after all: when braking collides with a mover coming at a robot
   that would stop in its way, the step the NMPC plans away is the better bet.

Why (docs/SAFETY.md): the remaining collisions of the standard campaign were single steps of
the one-iteration plan whipping the ball towards a barrier it already touched (tilted_start_033:
0.04 m -> -0.034 m within 0.2 s at 0.8 m/s). The CBF rows cannot refuse such a step once their
slack is active; a check on what the command leads to can.
"""

from __future__ import annotations

from typing import NamedTuple

import casadi
import numpy as np

from ballbot_msgs_py.codegen_cache import compiled
from ballbot_sim.dynamics import N_Q, N_U, N_X


class ShieldVerdict(NamedTuple):
    """What :meth:`BackupShield.gate` chose; ``kind`` is "nmpc", "backup" or "unsafe"."""

    u: np.ndarray
    kind: str
    gap: float          # the predicted smallest surface gap of the NMPC command's rollout [m]


def rollout_function(model, k_lqr: np.ndarray, period: float, steps: int,
                     torque_limit: float) -> casadi.Function:
    """``F(x0[10], u0[3], d[5], hold[10], latch) -> positions (2, steps + 1)``.

    ``u0`` is held for one ``period`` [s] from ``x0`` under the disturbance ``d``; then the LQR
    ``u = clip(-k_lqr (x - hold))`` runs for ``steps`` periods without disturbance. With
    ``latch = 1`` the hold point is the position and yaw reached after the first period,
    with ``latch = 0`` it is ``hold``. The output holds the ball position after each period.
    """
    x = casadi.SX.sym("x", N_X)
    hold = casadi.SX.sym("hold", N_X)
    u = casadi.fmin(casadi.fmax(-casadi.DM(k_lqr) @ (x - hold), -torque_limit), torque_limit)
    x_next = model.rk4_function(x, u, casadi.DM.zeros(N_Q), period)
    braking = casadi.Function("shield_brake_step", [x, hold], [x_next]).mapaccum(
        "shield_brake", steps, [0], [0])
    # MX outside, so that the braking stays one loop in the generated C (SX arguments would
    # inline all its steps)
    x0 = casadi.MX.sym("x0", N_X)
    u0 = casadi.MX.sym("u0", N_U)
    d = casadi.MX.sym("d", N_Q)
    given = casadi.MX.sym("hold", N_X)
    latch = casadi.MX.sym("latch")
    x1 = model.rk4_function(x0, u0, d, period)
    reached = casadi.vertcat(x1[0], x1[1], casadi.MX.zeros(2), x1[4],
                             casadi.MX.zeros(N_X - N_Q))
    hold_point = latch * reached + (1 - latch) * given
    xs = braking(x1, casadi.repmat(hold_point, 1, steps))
    positions = casadi.horzcat(x1[0:2], xs[0:2, :])
    name = f"ballbot_shield_{steps}x{int(round(period * 1e9))}ns"
    return casadi.Function(name, [x0, u0, d, given, latch], [positions],
                           ["x0", "u0", "d", "hold", "latch"], ["positions"])


#: m/s; an obstacle slower than this is static: a robot at rest is never hit by it
STATIC_SPEED = 1e-3


def obstacle_gaps(positions: np.ndarray, times: np.ndarray, centres: np.ndarray,
                  velocities: np.ndarray, radii: np.ndarray, robot_radius: float) -> np.ndarray:
    """Each obstacle's smallest surface gap (M,) [m] to the ball positions (K, 2) at ``times``
    (K,) [s] (centres (M, 2) at t = 0, velocities (M, 2), radii (M,))."""
    c = centres[None] + velocities[None] * times[:, None, None]
    gap = np.hypot(positions[:, None, 0] - c[..., 0], positions[:, None, 1] - c[..., 1])
    return (gap - radii[None] - robot_radius).min(axis=0)


class Gaps(NamedTuple):
    """A rollout's smallest surface gap to all obstacles and to the static ones [m]."""

    all: float
    static: float


class BackupShield:
    """The per-period safety check of the NMPC's command against braking after it.

    Parameters
    ----------
    model : BallbotModel
        The controller's nominal model.
    k_lqr : (3, 10) array
        The fallback LQR's gain for one ``period``.
    period : float
        Control period [s].
    horizon : float
        How long the braking is rolled out [s].
    torque_limit : float
        |u_i| bound of the LQR [N m].
    margin : float
        Smallest surface gap a safe rollout keeps [m].
    compile : bool
        Compile the rollout to C (cached); False interprets it.
    """

    def __init__(self, model, k_lqr, period: float, horizon: float, torque_limit: float,
                 margin: float, compile: bool = True):
        steps = max(1, int(round(horizon / period)))
        self.k_lqr = np.asarray(k_lqr, dtype=float)
        self.torque_limit = float(torque_limit)
        self.margin = float(margin)
        self.times = period * np.arange(1, steps + 2)
        self._rollout = compiled(rollout_function(model, self.k_lqr, period, steps,
                                                  torque_limit), enabled=compile)
        self.hold: np.ndarray | None = None
        self.counts = dict(nmpc=0, backup=0, unsafe=0)

    def predicted_gaps(self, x0, u0, d_hat, obstacles, robot_radius: float,
                       hold: np.ndarray | None = None) -> Gaps:
        """Smallest surface gaps [m] after ``u0`` for one period then braking (towards ``hold``,
        or towards the point reached when ``hold`` is None). ``obstacles`` are (centres at the
        estimate's instant (M, 2), velocities (M, 2), radii (M,))."""
        latch = 1.0 if hold is None else 0.0
        positions = np.asarray(self._rollout(x0, u0, d_hat, np.zeros(N_X) if hold is None
                                             else hold, latch)).T
        centres, velocities, radii = obstacles
        if not np.all(np.isfinite(positions)):
            return Gaps(-np.inf, -np.inf)      # the braking itself diverged: no way out
        if centres.shape[0] == 0:
            return Gaps(np.inf, np.inf)
        gaps = obstacle_gaps(positions, self.times, centres, velocities, radii, robot_radius)
        static = np.hypot(velocities[:, 0], velocities[:, 1]) < STATIC_SPEED
        return Gaps(float(gaps.min()), float(gaps[static].min()) if static.any() else np.inf)

    def backup(self, x0) -> np.ndarray:
        """The LQR torque (3,) towards the latched hold point."""
        u = -self.k_lqr @ (np.asarray(x0, dtype=float) - self.hold)
        return np.clip(u, -self.torque_limit, self.torque_limit)

    def gate(self, x0, u_nmpc, d_hat, obstacles, robot_radius: float) -> ShieldVerdict:
        """The torque (3,) to send at the estimate ``x0`` (10,) for the NMPC's ``u_nmpc``.

        ``d_hat`` (5,) acts over the first period only; ``obstacles`` as in
        :meth:`predicted_gaps`.
        """
        x0 = np.asarray(x0, dtype=float).reshape(N_X)
        nmpc = self.predicted_gaps(x0, u_nmpc, d_hat, obstacles, robot_radius)
        if nmpc.all >= self.margin:
            self.hold = None
            self.counts["nmpc"] += 1
            return ShieldVerdict(np.asarray(u_nmpc, dtype=float), "nmpc", nmpc.all)
        if self.hold is None:
            self.hold = np.zeros(N_X)
            self.hold[0:2] = x0[0:2]
            self.hold[4] = x0[4]
        u_backup = self.backup(x0)
        backup = self.predicted_gaps(x0, u_backup, d_hat, obstacles, robot_radius, self.hold)
        # braking is a sure way out from static obstacles only: so against them braking now
        # wins when it keeps more room than braking one period later
        if backup.all >= self.margin or (nmpc.static < self.margin
                                         and backup.static > nmpc.static):
            self.counts["backup"] += 1
            return ShieldVerdict(u_backup, "backup", nmpc.all)
        self.hold = None
        self.counts["unsafe"] += 1
        return ShieldVerdict(np.asarray(u_nmpc, dtype=float), "unsafe", nmpc.all)
