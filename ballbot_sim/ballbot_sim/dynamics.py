"""Euler-Lagrange model of the 3D ballbot (eq. 1-10 of the paper), derived symbolically in CasADi.

This is the one dynamics definition of the project: the simulator integrates it numerically, the
ESO evaluates its input gain and known acceleration, and the NMPC uses it symbolically.

Derivation (see ``ballbot_sim/MODEL.md`` for the assumptions and checks)
-------------------------------------------------------------------------
Generalized coordinates ``q = [x, y, phi_x, phi_y, phi_z]``: ball centre on the floor and the body's
roll-pitch-yaw with ``R = Rx(phi_x) Ry(phi_y) Rz(phi_z)`` (eq. 5). State ``x = [q, q_dot]``.

* Ball: rolls without slip, ``w_ball = [-y_dot, x_dot, 0] / r_b`` in the world frame;
  ``T_b = 1/2 m_b |p_b_dot|^2 + 1/2 J_b |w_ball|^2``. Its spin about the vertical is neglected.
* Body: COM at ``p_a = p_b + R [0, 0, l]``; body-frame angular velocity ``w = vee(R^T R_dot)``;
  ``T_a = 1/2 m_a |p_a_dot|^2 + 1/2 w^T J_a w``; ``V_a = m_a g l cos(phi_x) cos(phi_y)``.
* Omniwheels i = 1..3 at zenith ``alpha`` and azimuths 0, 120, 240 deg in the body frame: contact
  direction ``n_i``, drive direction ``d_i = [-sin b_i, cos b_i, 0]``, axle ``m_i = n_i x d_i``. No
  slip along the drive direction between ball and body gives
  ``r_c psi_dot_i = r_b (R^T w_ball - w) . m_i``, i.e. ``psi_dot = J(q) q_dot``;
  ``T_c = 1/2 J_c |psi_dot|^2``.
* ``M = d^2 T / d q_dot^2``; ``C`` from the Christoffel symbols of ``M`` (so ``M_dot - 2C`` is
  skew-symmetric); ``G = dV/dq``; ``Q = J^T`` by virtual work (``tau . psi_dot = (J^T tau) . q_dot``).

Equation (10): ``M(q) q_ddot + C(q, q_dot) q_dot + G(q) + D = Q(q) u``, with ``u`` the three wheel
torques [N m] (positive torque accelerates ``psi_i`` positively) and ``D`` a generalized
disturbance force (eq. 26). The forward dynamics use a linear solve of the 5x5 system, never a
symbolic inverse, to keep the expressions the NMPC differentiates small.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import casadi
import numpy as np

from ballbot_msgs_py.config import require
from ballbot_msgs_py.param_specs import ParamDoc, describe

N_Q = 5
N_X = 10
N_U = 3


@dataclass(frozen=True)
class ModelParams:
    """Physical parameters of the ballbot (Table 1). SI units; ``wheel_zenith_deg`` in degrees."""

    m_a: float = 4.65
    m_b: float = 0.6
    r_b: float = 0.11
    r_c: float = 0.05
    J_a: tuple[float, float, float] = (0.2, 0.2, 0.05)
    J_b: float = 0.006
    J_c: float = 0.0002
    l: float = 0.5
    g: float = 9.81
    wheel_zenith_deg: float = 45.0

    def __post_init__(self) -> None:
        for name in ("m_a", "m_b", "r_b", "r_c", "J_b", "J_c", "l", "g"):
            value = getattr(self, name)
            require(isinstance(value, (int, float)) and math.isfinite(value) and value > 0,
                    name, f"must be a finite number > 0, got {value!r}")
        require(len(self.J_a) == 3 and all(math.isfinite(v) and v > 0 for v in self.J_a),
                "J_a", f"must be three finite numbers > 0, got {self.J_a!r}")
        require(0.0 < self.wheel_zenith_deg < 90.0, "wheel_zenith_deg",
                f"must be in (0, 90), got {self.wheel_zenith_deg!r}")

    def replace(self, **changes: float) -> "ModelParams":
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)


describe(ModelParams, {
    "m_a": ParamDoc("body mass, wheels included (Table 1)", "kg", "(0, inf)"),
    "m_b": ParamDoc("ball mass", "kg", "(0, inf)"),
    "r_b": ParamDoc("ball radius", "m", "(0, inf)"),
    "r_c": ParamDoc("omniwheel radius", "m", "(0, inf)"),
    "J_a": ParamDoc("body inertia about its centre of mass, diagonal [x, y, z]", "kg m^2"),
    "J_b": ParamDoc("ball inertia", "kg m^2", "(0, inf)"),
    "J_c": ParamDoc("omniwheel inertia about its axle", "kg m^2", "(0, inf)"),
    "l": ParamDoc("distance from the ball centre to the body's centre of mass", "m", "(0, inf)"),
    "g": ParamDoc("gravitational acceleration", "m/s^2", "(0, inf)"),
    "wheel_zenith_deg": ParamDoc("zenith angle alpha of the omniwheel contacts", "deg", "(0, 90)"),
})


def rotation_matrix(phi_x, phi_y, phi_z):
    """``R = Rx(phi_x) Ry(phi_y) Rz(phi_z)`` (eq. 5) as a CasADi expression, body -> world."""
    cx, sx = casadi.cos(phi_x), casadi.sin(phi_x)
    cy, sy = casadi.cos(phi_y), casadi.sin(phi_y)
    cz, sz = casadi.cos(phi_z), casadi.sin(phi_z)
    rx = casadi.vertcat(casadi.horzcat(1, 0, 0), casadi.horzcat(0, cx, -sx), casadi.horzcat(0, sx, cx))
    ry = casadi.vertcat(casadi.horzcat(cy, 0, sy), casadi.horzcat(0, 1, 0), casadi.horzcat(-sy, 0, cy))
    rz = casadi.vertcat(casadi.horzcat(cz, -sz, 0), casadi.horzcat(sz, cz, 0), casadi.horzcat(0, 0, 1))
    return rx @ ry @ rz


def _vee(skew):
    return casadi.vertcat(skew[2, 1], skew[0, 2], skew[1, 0])


def paper_disturbance(t: float) -> np.ndarray:
    """Generalized disturbance force D(t) of eq. (26), shape (5,)."""
    s20 = 5.0 * math.sin(20.0 * math.pi * t)
    s90 = math.sin(90.0 * math.pi * t)
    return np.array([s20, s20, 0.45 * s90, 0.45 * s90, 0.55 * s90])


def paper_disturbance_expression(t):
    """D(t) of eq. (26) as a CasADi expression of the (symbolic) time ``t``, (5, 1)."""
    s20 = 5.0 * casadi.sin(20.0 * math.pi * t)
    s90 = casadi.sin(90.0 * math.pi * t)
    return casadi.vertcat(s20, s20, 0.45 * s90, 0.45 * s90, 0.55 * s90)


def wheel_directions(params: ModelParams) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(contact direction n_i, drive direction d_i, axle m_i = n_i x d_i) of each omniwheel in
    the body frame, (3,) each, at zenith ``wheel_zenith_deg`` and azimuths 0, 120, 240 deg."""
    alpha = math.radians(params.wheel_zenith_deg)
    out = []
    for beta in (0.0, 2.0 * math.pi / 3.0, 4.0 * math.pi / 3.0):
        n_i = np.array([math.sin(alpha) * math.cos(beta), math.sin(alpha) * math.sin(beta),
                        math.cos(alpha)])
        d_i = np.array([-math.sin(beta), math.cos(beta), 0.0])
        out.append((n_i, d_i, np.cross(n_i, d_i)))
    return out


def _column(values):
    """A column of constants: a DM for numbers (as the numeric model always built it), an SX of
    the symbols for a parametric model."""
    values = list(values)
    if all(isinstance(v, (int, float)) for v in values):
        return casadi.DM(values)
    return casadi.vertcat(*values)


def _equations(p, q, qd, u, d):
    """The equations of motion (10) of the module docstring for parameters ``p``: a ModelParams,
    or a :class:`_PlantSymbols` whose fields are SX symbols (``wheel_zenith_deg`` stays a number).

    Returns (M, C, G, Q, J, T, V, q_ddot) as SX expressions of q, q_dot, u, d (and the symbols).
    """
    rot = rotation_matrix(q[2], q[3], q[4])
    rot_dot = casadi.reshape(casadi.jtimes(casadi.vec(rot), q, qd), 3, 3)
    w_body = _vee(rot.T @ rot_dot)
    w_ball = casadi.vertcat(-qd[1], qd[0], 0) / p.r_b
    p_b_dot = casadi.vertcat(qd[0], qd[1], 0)
    p_a = casadi.vertcat(q[0], q[1], 0) + rot @ _column([0, 0, p.l])
    p_a_dot = casadi.jtimes(p_a, q, qd)

    wheel_axles = np.array([m_i for _, _, m_i in wheel_directions(p)])
    w_rel = rot.T @ w_ball - w_body
    psi_dot = p.r_b / p.r_c * (casadi.DM(wheel_axles) @ w_rel)
    jac_wheel = casadi.jacobian(psi_dot, qd)  # psi_dot is linear in qd

    j_a = casadi.diag(_column(p.J_a))
    kinetic = (0.5 * p.m_b * casadi.dot(p_b_dot, p_b_dot)
               + 0.5 * p.J_b * casadi.dot(w_ball, w_ball)
               + 0.5 * p.m_a * casadi.dot(p_a_dot, p_a_dot)
               + 0.5 * casadi.dot(w_body, j_a @ w_body)
               + 0.5 * p.J_c * casadi.dot(psi_dot, psi_dot))
    potential = p.m_a * p.g * p_a[2]

    mass, _ = casadi.hessian(kinetic, qd)
    gravity = casadi.gradient(potential, q)
    # Christoffel symbols: C_ij = sum_k 1/2 (dM_ij/dq_k + dM_ik/dq_j - dM_jk/dq_i) qd_k
    dmass = [casadi.jacobian(mass[:, j], q) for j in range(N_Q)]  # dmass[j][i, k] = dM_ij/dq_k
    coriolis = casadi.SX.zeros(N_Q, N_Q)
    for i in range(N_Q):
        for j in range(N_Q):
            acc = 0
            for k in range(N_Q):
                acc += 0.5 * (dmass[j][i, k] + dmass[k][i, j] - dmass[j][k, i]) * qd[k]
            coriolis[i, j] = acc
    input_matrix = jac_wheel.T
    bias = coriolis @ qd + gravity
    qdd = casadi.solve(mass, input_matrix @ u - bias - d)
    return mass, coriolis, gravity, input_matrix, jac_wheel, kinetic, potential, qdd


#: The ModelParams fields a parametric plant takes as its input ``theta``, in this order (J_a is
#: three entries, so ``theta`` has PLANT_VECTOR_SIZE); wheel_zenith_deg (the geometry) stays fixed.
PLANT_FIELDS = ("m_a", "m_b", "r_b", "r_c", "J_a", "J_b", "J_c", "l", "g")
PLANT_VECTOR_SIZE = 11


def plant_vector(params: ModelParams) -> np.ndarray:
    """``theta`` (PLANT_VECTOR_SIZE,) of ``params`` for :func:`parametric_integrator`."""
    return np.array([v for name in PLANT_FIELDS for v in np.atleast_1d(getattr(params, name))],
                    dtype=float)


@dataclass(frozen=True)
class _PlantSymbols:
    """ModelParams' fields as SX symbols (a parametric plant), the geometry as a number."""

    m_a: object
    m_b: object
    r_b: object
    r_c: object
    J_a: tuple
    J_b: object
    J_c: object
    l: object
    g: object
    wheel_zenith_deg: float


def parametric_integrator(wheel_zenith_deg: float, dt: float, steps: int,
                          disturbance: str = "paper") -> casadi.Function:
    """``F(x[10], u[3], t0, theta[11]) -> x[10]``: :meth:`BallbotModel.integrator` for the plant
    ``theta`` (:func:`plant_vector`) given at each call instead of built in.

    One compiled function then serves every plant of that geometry: a campaign's plant mismatch
    (each scenario its own masses and inertias) compiled a new C integrator per scenario, 10-40 s
    of gcc at the start of every run.
    """
    theta = casadi.SX.sym("theta", PLANT_VECTOR_SIZE)
    p = _PlantSymbols(theta[0], theta[1], theta[2], theta[3], (theta[4], theta[5], theta[6]),
                      theta[7], theta[8], theta[9], theta[10], float(wheel_zenith_deg))
    q = casadi.SX.sym("q", N_Q)
    qd = casadi.SX.sym("qd", N_Q)
    u = casadi.SX.sym("u", N_U)
    d = casadi.SX.sym("d", N_Q)
    qdd = _equations(p, q, qd, u, d)[-1]
    f = casadi.Function("ballbot_forward_dynamics_plant", [casadi.vertcat(q, qd), u, d, theta],
                        [casadi.vertcat(qd, qdd)])
    x = casadi.SX.sym("x", N_X)
    u = casadi.SX.sym("u", N_U)
    t0 = casadi.SX.sym("t0")
    xk = _rk4_steps(lambda xs, us, ds: f(xs, us, ds, theta), x, u, t0, dt, steps, disturbance)
    name = f"ballbot_plant_rk4_{steps}x{int(round(dt * 1e9))}ns_{disturbance}"
    return casadi.Function(name, [x, u, t0, theta], [xk], ["x", "u", "t0", "theta"], ["x_next"])


def _rk4_steps(f, x, u, t0, dt: float, steps: int, disturbance: str):
    """``steps`` classical RK4 steps of ``dt`` of ``f(x, u, d)`` from time ``t0``, ``u`` held and
    D(t) of eq. (26) at each stage time (``"paper"``) or zero (``"none"``)."""
    if disturbance not in ("paper", "none"):
        raise ValueError(f"disturbance: expected 'paper' or 'none', got {disturbance!r}")

    def d_at(t):
        return paper_disturbance_expression(t) if disturbance == "paper" else casadi.DM.zeros(N_Q)

    xk = x
    for k in range(steps):
        t = t0 + k * dt
        k1 = f(xk, u, d_at(t))
        k2 = f(xk + dt / 2 * k1, u, d_at(t + dt / 2))
        k3 = f(xk + dt / 2 * k2, u, d_at(t + dt / 2))
        k4 = f(xk + dt * k3, u, d_at(t + dt))
        xk = xk + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return xk


class BallbotModel:
    """Symbolic and numeric ballbot dynamics for one set of :class:`ModelParams`.

    Attributes
    ----------
    forward_dynamics : casadi.Function
        ``f(x[10], u[3], d[5]) -> x_dot[10]``, SX-based, usable with SX or MX arguments.
    n_q, n_x, n_u : int
        5, 10 and 3.
    """

    n_q = N_Q
    n_x = N_X
    n_u = N_U

    def __init__(self, params: ModelParams | None = None):
        self.params = params or ModelParams()
        q = casadi.SX.sym("q", N_Q)
        qd = casadi.SX.sym("qd", N_Q)
        u = casadi.SX.sym("u", N_U)
        d = casadi.SX.sym("d", N_Q)
        x = casadi.vertcat(q, qd)
        (mass, coriolis, gravity, input_matrix, jac_wheel, kinetic, potential,
         qdd) = _equations(self.params, q, qd, u, d)
        # (3, 3), rows m_i in the body frame
        self.wheel_axles = np.array([m_i for _, _, m_i in wheel_directions(self.params)])
        bias = coriolis @ qd + gravity

        self.forward_dynamics = casadi.Function(
            "ballbot_forward_dynamics", [x, u, d], [casadi.vertcat(qd, qdd)],
            ["x", "u", "d"], ["x_dot"])
        self._mass = casadi.Function("M", [q], [mass])
        self._coriolis = casadi.Function("C", [q, qd], [coriolis])
        self._gravity = casadi.Function("G", [q], [gravity])
        self._input_matrix = casadi.Function("Q", [q], [input_matrix])
        self._wheel_jacobian = casadi.Function("J", [q], [jac_wheel])
        self._wheel_speeds = casadi.Function("wheel_speeds", [x], [jac_wheel @ qd])
        self._energy = casadi.Function("E", [x], [kinetic + potential])
        gain = casadi.solve(mass, input_matrix)
        known = -casadi.solve(mass, bias)
        self._input_gain = casadi.Function("b", [q], [gain])
        self._known_acceleration = casadi.Function("f_known", [x], [known])
        self._observer_terms = casadi.Function("eso_terms", [x], [gain, known])
        x_dot = casadi.vertcat(qd, qdd)
        self._linearization = casadi.Function(
            "AB", [x, u, d], [casadi.jacobian(x_dot, x), casadi.jacobian(x_dot, u)])
        dt = casadi.SX.sym("dt")
        self.rk4_function = casadi.Function(
            "ballbot_rk4", [x, u, d, dt], [rk4(self.forward_dynamics, x, u, d, dt)],
            ["x", "u", "d", "dt"], ["x_next"])

    def integrator(self, dt: float, steps: int, disturbance: str = "paper") -> casadi.Function:
        """``F(x[10], u[3], t0) -> x[10]`` after ``steps`` RK4 steps of ``dt`` [s] from time ``t0``.

        ``u`` is held (zero-order hold); with ``disturbance="paper"`` D(t) of eq. (26) is evaluated
        at every RK4 stage time, with ``"none"`` it is zero. Batching steps in one call removes the
        per-call overhead (about 50 us from Python), so compile it with
        :func:`ballbot_msgs_py.codegen_cache.compiled` for simulation.
        """
        x = casadi.SX.sym("x", N_X)
        u = casadi.SX.sym("u", N_U)
        t0 = casadi.SX.sym("t0")
        xk = _rk4_steps(self.forward_dynamics, x, u, t0, dt, steps, disturbance)
        name = f"ballbot_rk4_{steps}x{int(round(dt * 1e9))}ns_{disturbance}"
        return casadi.Function(name, [x, u, t0], [xk], ["x", "u", "t0"], ["x_next"])

    # ---- numeric interface -------------------------------------------------------------------
    def xdot(self, x, u, d=None) -> np.ndarray:
        """State derivative, shape (10,), for state (10,), torques (3,) and disturbance (5,)."""
        d = np.zeros(N_Q) if d is None else d
        return np.asarray(self.forward_dynamics(x, u, d)).ravel()

    def rk4_step(self, x, u, d, dt: float) -> np.ndarray:
        """One classical RK4 step of length ``dt`` [s], ``u`` and ``d`` held; returns (10,)."""
        d = np.zeros(N_Q) if d is None else d
        return np.asarray(self.rk4_function(x, u, d, dt)).ravel()

    def mass_matrix(self, q) -> np.ndarray:
        """M(q), (5, 5)."""
        return np.asarray(self._mass(q))

    def coriolis_matrix(self, q, qd) -> np.ndarray:
        """C(q, q_dot), (5, 5)."""
        return np.asarray(self._coriolis(q, qd))

    def gravity(self, q) -> np.ndarray:
        """G(q), (5,)."""
        return np.asarray(self._gravity(q)).ravel()

    def input_matrix(self, q) -> np.ndarray:
        """Q(q) = J(q)^T, (5, 3)."""
        return np.asarray(self._input_matrix(q))

    def wheel_jacobian(self, q) -> np.ndarray:
        """J(q) with psi_dot = J q_dot, (3, 5) [rad/s per generalized velocity]."""
        return np.asarray(self._wheel_jacobian(q))

    def wheel_speeds(self, x) -> np.ndarray:
        """Omniwheel speeds psi_dot [rad/s], (3,)."""
        return np.asarray(self._wheel_speeds(np.asarray(x, dtype=float))).ravel()

    def wheel_speed_function(self, count: int = 1) -> casadi.Function:
        """``psi_dot(X[10, count]) -> (3, count)``: the wheel speeds [rad/s] of ``count`` states
        (columns) in one evaluation, e.g. through ``codegen_cache.BufferedCall``."""
        return self._wheel_speeds if count == 1 else self._wheel_speeds.map(count)

    def input_gain(self, q) -> np.ndarray:
        """b(q) = M^-1 Q, (5, 3): generalized acceleration per N m of wheel torque."""
        return np.asarray(self._input_gain(q))

    def known_acceleration(self, x) -> np.ndarray:
        """f_known = -M^-1 (C q_dot + G), (5,)."""
        return np.asarray(self._known_acceleration(x)).ravel()

    @property
    def known_acceleration_function(self) -> casadi.Function:
        """``f_known(x[10]) -> (5,)`` as a CasADi function, to compile (the controller does)."""
        return self._known_acceleration

    def observer_terms(self, x) -> tuple[np.ndarray, np.ndarray]:
        """(b(q), f_known(x)) in one evaluation, for the ESO's per-sample cost."""
        gain, known = self._observer_terms(x)
        return np.asarray(gain), np.asarray(known).ravel()

    def energy(self, x) -> float:
        """Total mechanical energy T + V [J]."""
        return float(self._energy(x))

    def linearize(self, x0=None, u0=None, d0=None) -> tuple[np.ndarray, np.ndarray]:
        """Continuous-time Jacobians (A (10, 10), B (10, 3)) of the forward dynamics."""
        x0 = np.zeros(N_X) if x0 is None else x0
        u0 = np.zeros(N_U) if u0 is None else u0
        d0 = np.zeros(N_Q) if d0 is None else d0
        a, b = self._linearization(x0, u0, d0)
        return np.asarray(a), np.asarray(b)


def rk4(f: casadi.Function, x, u, d, dt):
    """Symbolic classical RK4 step of ``x_dot = f(x, u, d)``; works for SX, MX and numbers."""
    k1 = f(x, u, d)
    k2 = f(x + dt / 2 * k1, u, d)
    k3 = f(x + dt / 2 * k2, u, d)
    k4 = f(x + dt * k3, u, d)
    return x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
