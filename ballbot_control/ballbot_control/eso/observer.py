"""Linear Extended State Observer (eq. 13 of the paper) for the five generalized coordinates.

Continuous-time observer, per coordinate ``j`` (``q1_hat``, ``q2_hat``, ``q3_hat`` estimate q,
q_dot and the total disturbance ``f``), with the measured coordinate ``y = q``::

    q1_hat' = q2_hat + alpha_1 / eps   (y - q1_hat)
    q2_hat' = q3_hat + alpha_2 / eps^2 (y - q1_hat) + [b(q) u]_j,   b(q) = M(q)^-1 Q(q)
    q3_hat' =          alpha_3 / eps^3 (y - q1_hat)

With eq. (10)'s sign, ``q_ddot = b(q) u + f`` where ``f = -M^-1 (C q_dot + G) - M^-1 D``; so
``q3_hat -> f`` and ``d_hat = q3_hat - f_known(q1_hat, q2_hat) -> -M^-1 D`` (the *external* part,
with a minus sign). Theorem 1 needs H of eq. (14) Hurwitz: ``s^3 + a1 s^2 + a2 s + a3`` with
``a1 > 0, a3 > 0, a1 a2 > a3``; :class:`EsoConfig` refuses anything else.

Discretization
--------------
The linear part (the 3x3 companion block, the same for all five coordinates) is discretized
*exactly*: one matrix exponential of an augmented matrix per sample period (cached per period, so
uneven stamps cost one ``expm`` per new period). It is computed in the scaled coordinates
``w = [q1, eps q2, eps^2 q3]`` and time ``t / eps``, where the block is ``H`` itself, so the
exponential is well conditioned. Inputs over a sample interval (t_{k-1}, t_k]:

* ``b(q) u``: zero-order hold, with ``u`` the command in force over the interval and ``b``
  evaluated at the mean of the two measured q bounding it (midpoint rule);
* the measurement: first-order hold (linear between y_{k-1} and y_k, both known at t_k;
  ``measurement_hold="foh"``, default) or the classical zero-order hold of y_{k-1}
  (``"zoh"``, which delays the information by one sample).

Rate needed, and why
--------------------
With Table 1's gains (4.1, 8.1, 1.5, eps = 0.01) the observer poles are ``eig(H) / eps`` =
-20.5 and -194.7 +/- 187.3j rad/s (|s| = 270 rad/s). The exact discretization is stable at *any*
sample period (its eigenvalues are ``exp(s T)``). What the period limits is accuracy: the holds of
``b(q) u`` and of q are exact only if q is (close to) linear over a sample, so the period must be
short on the scale of the fast poles, ``T << 1 / 270 s = 3.7 ms``. The default epsilon, 0.005,
doubles every pole (|s| = 540 rad/s) and halves that scale; it was chosen in closed loop, against
plants up to 20 % off the model (docs/SAFETY.md). Measured by
``tests/bench_eso.py`` (LQR at 50 Hz on the estimate; RMS over 0.5..5 s):

=================  ===========  ===========  ===========
tilt-estimate RMS   200 Hz       500 Hz       1000 Hz
=================  ===========  ===========  ===========
D(t), FOH          0.0019 deg   0.0023 deg   0.0024 deg
D(t), ZOH          0.015 deg    0.0061 deg   0.0038 deg
5 deg, no D, FOH*  0.0057 deg   0.0035 deg   0.0031 deg
5 deg, no D, ZOH*  0.15 deg     0.044 deg    0.020 deg
=================  ===========  ===========  ===========

(* maximum error while recovering from a 5 deg tilt, estimator initialized at rest.) With FOH
the error under D(t) is the continuous observer's own (its 270 rad/s bandwidth against the
45 Hz = 283 rad/s part of eq. 26) and hardly depends on the rate from 200 Hz up; the tilt-rate
estimate RMS is about 1.0 deg/s at every rate for the same reason. ZOH's error scales with T
(mostly its one-sample delay). So: FOH at >= 200 Hz meets the 0.2 deg bound by two orders of
magnitude. The default measurement rate is 200 Hz (T = 5 ms = 1.35 / 270 rad/s): as accurate as
500 Hz under D(t), and 2.5x fewer messages through the sim -> ESO chain, which is what limits the
ROS graph's speed on a 2-core machine (lockstep ``paper_moving`` RTF 1.36 at 500 Hz, 1.56 at
200 Hz, measured with ``orchestrate.py run``).

Pure: numpy, scipy and CasADi only.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass

import casadi
import numpy as np
import scipy.linalg

from ballbot_control.errors import InputError
from ballbot_msgs_py.config import require
from ballbot_sim.dynamics import N_Q, N_U

HOLDS = ("foh", "zoh")


@dataclass(frozen=True)
class EsoConfig:
    """Gains and sampling of the ESO.

    Parameters
    ----------
    alpha_1, alpha_2, alpha_3 : float
        Observer gains of eq. (13) (Table 1: 4.1, 8.1, 1.5). H of eq. (14) must be Hurwitz.
    epsilon : float
        Bandwidth parameter of eq. (13), > 0. Poles scale as 1 / epsilon. Table 1 gives 0.01;
        the default 0.005 doubles the bandwidth, so that d_hat follows a plant up to 20 % off
        the model in tight spots (the safety campaign's last three collisions: docs/SAFETY.md).
    sample_period : float
        Nominal measurement period [s]; its discretization is built at start-up. The dataclass
        default is 2 ms (500 Hz); ``eso_node`` passes ``1 / measurement_rate`` (5 ms at its
        default 200 Hz).
        Other periods are discretized on first use and cached.
    measurement_hold : str
        ``"foh"`` (linear between consecutive measurements, default) or ``"zoh"``.
    max_cached_periods : int
        How many distinct sample periods keep their discretization (least recently used first out).
    """

    alpha_1: float = 4.1
    alpha_2: float = 8.1
    alpha_3: float = 1.5
    epsilon: float = 0.005
    sample_period: float = 0.002
    measurement_hold: str = "foh"
    max_cached_periods: int = 64

    def __post_init__(self) -> None:
        for name in ("alpha_1", "alpha_2", "alpha_3", "epsilon", "sample_period"):
            value = getattr(self, name)
            require(isinstance(value, (int, float)) and math.isfinite(value), name,
                    f"must be a finite number, got {value!r}")
        require(self.epsilon > 0, "epsilon", f"must be > 0 (Theorem 1), got {self.epsilon!r}")
        require(self.sample_period > 0, "sample_period", f"must be > 0 s, got {self.sample_period!r}")
        require(self.measurement_hold in HOLDS, "measurement_hold",
                f"must be one of {', '.join(HOLDS)}, got {self.measurement_hold!r}")
        require(isinstance(self.max_cached_periods, int) and self.max_cached_periods >= 1,
                "max_cached_periods", f"must be an integer >= 1, got {self.max_cached_periods!r}")
        # det(sI - H) = s^3 + a1 s^2 + a2 s + a3; Routh-Hurwitz is exact (eigenvalues of a
        # marginal case come out with a real part of +-1e-16 either way)
        hurwitz = (self.alpha_1 > 0 and self.alpha_3 > 0
                   and self.alpha_1 * self.alpha_2 > self.alpha_3)
        eig = np.linalg.eigvals(self.h_matrix())
        require(hurwitz, "alpha_1/alpha_2/alpha_3",
                "H of eq. (14) is not Hurwitz (need alpha_1 > 0, alpha_3 > 0, alpha_1*alpha_2 > "
                f"alpha_3): alpha = ({self.alpha_1}, {self.alpha_2}, {self.alpha_3}), eigenvalues "
                + ", ".join(f"{complex(e):.3g}" for e in eig))

    def h_matrix(self) -> np.ndarray:
        """H of eq. (14), (3, 3)."""
        return np.array([[-self.alpha_1, 1.0, 0.0],
                         [-self.alpha_2, 0.0, 1.0],
                         [-self.alpha_3, 0.0, 0.0]])

    def poles(self) -> np.ndarray:
        """Continuous-time observer poles eig(H) / epsilon [rad/s], (3,) complex."""
        return np.linalg.eigvals(self.h_matrix()) / self.epsilon


@dataclass(frozen=True)
class Discretization:
    """Exact discretization of one coordinate's observer block over one period ``dt`` [s].

    ``z_k = phi z_{k-1} + g_y y_{k-1} + g_r (y_k - y_{k-1}) / dt + g_v v`` with ``z = [q1, q2, q3]``
    (rows), ``y`` the measured coordinate held linearly and ``v = [b(q) u]_j`` held constant.
    """

    dt: float
    phi: np.ndarray  # (3, 3)
    g_y: np.ndarray  # (3,)
    g_r: np.ndarray  # (3,)
    g_v: np.ndarray  # (3,)
    gamma: np.ndarray  # (3, 3): columns g_y, g_r, g_v


def discretize(config: EsoConfig, dt: float) -> Discretization:
    """Matrix exponential of the augmented system ``[w; y; r; v]`` over ``dt`` [s].

    In scaled coordinates ``w = S z``, ``S = diag(1, eps, eps^2)``:
    ``w' = (H w + a y) / eps + [0, eps v, 0]``, ``y' = r``, ``r' = v' = 0``.
    """
    if not (math.isfinite(dt) and dt > 0):
        raise InputError(f"sample period must be finite and > 0 s, got {dt!r}")
    eps = config.epsilon
    a = np.array([config.alpha_1, config.alpha_2, config.alpha_3])
    aug = np.zeros((6, 6))
    aug[:3, :3] = config.h_matrix() / eps
    aug[:3, 3] = a / eps
    aug[1, 5] = eps
    aug[3, 4] = 1.0
    ex = scipy.linalg.expm(aug * dt)
    scale = np.array([1.0, eps, eps * eps])
    phi = ex[:3, :3] * scale[None, :] / scale[:, None]
    gamma = ex[:3, 3:6] / scale[:, None]
    return Discretization(dt=dt, phi=phi, g_y=gamma[:, 0], g_r=gamma[:, 1], g_v=gamma[:, 2],
                          gamma=gamma)


@dataclass(frozen=True)
class EsoEstimate:
    """The observer's output at one instant. Arrays are (5,), in the order of q.

    Attributes
    ----------
    q1 : np.ndarray
        Position estimate [m, m, rad, rad, rad].
    q2 : np.ndarray
        Velocity estimate [m/s, rad/s].
    q3 : np.ndarray
        Total-disturbance estimate f [m/s^2, rad/s^2].
    """

    q1: np.ndarray
    q2: np.ndarray
    q3: np.ndarray

    @property
    def state(self) -> np.ndarray:
        """[q1, q2], (10,), the estimated plant state."""
        return np.concatenate([self.q1, self.q2])


def _model_functions(model) -> tuple[casadi.Function, casadi.Function]:
    """``bu(q, u) = M^-1 Q u`` and ``f_known(x) = -M^-1 (C qd + G)`` from the forward dynamics."""
    q = casadi.SX.sym("q", N_Q)
    u = casadi.SX.sym("u", N_U)
    x = casadi.SX.sym("x", 2 * N_Q)
    zero_d = casadi.DM.zeros(N_Q)
    qdd_u = model.forward_dynamics(casadi.vertcat(q, casadi.DM.zeros(N_Q)), u, zero_d)[N_Q:]
    gain = casadi.jacobian(qdd_u, u)  # qdd is affine in u: the Jacobian is b(q) exactly
    bu = casadi.Function("eso_input_acceleration", [q, u], [gain @ u])
    known = model.forward_dynamics(x, casadi.DM.zeros(N_U), zero_d)[N_Q:]
    f_known = casadi.Function("eso_known_acceleration", [x], [known])
    return bu, f_known


class ExtendedStateObserver:
    """Discrete-time ESO of eq. (13) on a :class:`ballbot_sim.dynamics.BallbotModel`.

    Parameters
    ----------
    model : BallbotModel
        The (nominal) model whose ``b(q)`` and ``f_known`` the observer uses.
    config : EsoConfig
        Gains and sampling; validated (Hurwitz) at its construction.
    compile_functions : bool
        Compile the two model evaluations to native code (cached on disk); else interpreted.

    Notes
    -----
    The first :meth:`update` initializes ``q1 = y``, ``q2 = 0``, ``q3 = 0``. Each later call
    advances the observer from the previous measurement's time to this one's.
    """

    def __init__(self, model, config: EsoConfig | None = None, compile_functions: bool = True):
        self.config = config or EsoConfig()
        self.model = model
        from ballbot_msgs_py.codegen_cache import BufferedCall, compiled

        bu, f_known = _model_functions(model)
        if compile_functions:
            bu, f_known = compiled(bu), compiled(f_known)
        # called through buffers: a plain call's conversions cost more than the evaluation,
        # and this runs for every measurement (200 Hz)
        self._bu = BufferedCall(bu)
        self._f_known = BufferedCall(f_known)
        self._cache: OrderedDict[int, Discretization] = OrderedDict()
        self.discretization(self.config.sample_period)
        self._z: np.ndarray | None = None  # (3, 5): rows q1, q2, q3
        self._y_prev: np.ndarray | None = None

    # ---- discretization cache ------------------------------------------------------------------
    def discretization(self, dt: float) -> Discretization:
        """The (cached) exact discretization for period ``dt`` [s]; keyed on whole nanoseconds."""
        key = int(round(dt * 1e9))
        found = self._cache.get(key)
        if found is not None:
            self._cache.move_to_end(key)
            return found
        disc = discretize(self.config, key * 1e-9 if key > 0 else dt)
        self._cache[key] = disc
        while len(self._cache) > self.config.max_cached_periods:
            self._cache.popitem(last=False)
        return disc

    @property
    def cached_periods(self) -> list[float]:
        """Periods [s] whose discretization is cached, least recently used first."""
        return [k * 1e-9 for k in self._cache]

    # ---- state ---------------------------------------------------------------------------------
    @property
    def initialized(self) -> bool:
        """True once a first measurement has been taken."""
        return self._z is not None

    def reset(self) -> None:
        """Forget the state; the next :meth:`update` initializes again."""
        self._z = None
        self._y_prev = None

    def initialize(self, q) -> EsoEstimate:
        """Set ``q1 = q``, ``q2 = 0``, ``q3 = 0`` from a measurement ``q`` (5,)."""
        y = _as_vector(q, N_Q, "measurement")
        self._z = np.zeros((3, N_Q))
        self._z[0] = y
        self._y_prev = y
        return self.estimate

    def update(self, q, u, dt: float | None = None) -> EsoEstimate:
        """Advance to a new measurement.

        Parameters
        ----------
        q : array_like, (5,)
            Measured generalized coordinates at the new instant [m, m, rad, rad, rad].
        u : array_like, (3,)
            Wheel torques [N m] in force over the interval since the previous measurement
            (already saturated as the plant saturates them).
        dt : float, optional
            Time since the previous measurement [s]; default ``config.sample_period``.

        Returns
        -------
        EsoEstimate
            The estimate at the new instant (on the first call: the initialization).

        Raises
        ------
        InputError
            Non-finite or mis-shaped ``q`` / ``u``, or ``dt <= 0``; the state is unchanged.
        """
        y = _as_vector(q, N_Q, "measurement")
        if self._z is None:
            return self.initialize(y)
        torque = _as_vector(u, N_U, "torque command")
        disc = self.discretization(self.config.sample_period if dt is None else dt)
        q_mid = 0.5 * (y + self._y_prev)
        v = np.asarray(self._bu(q_mid, torque)).ravel()
        inputs = np.empty((3, N_Q))
        inputs[0] = self._y_prev
        inputs[1] = (y - self._y_prev) / disc.dt if self.config.measurement_hold == "foh" else 0.0
        inputs[2] = v
        z = disc.phi @ self._z + disc.gamma @ inputs
        if not np.isfinite(z).all():
            raise InputError("observer state became non-finite; input rejected")
        self._z = z
        self._y_prev = y
        return self.estimate

    @property
    def estimate(self) -> EsoEstimate:
        """The current estimate (copies). Raises InputError before the first measurement."""
        if self._z is None:
            raise InputError("the observer has no measurement yet")
        return EsoEstimate(q1=self._z[0].copy(), q2=self._z[1].copy(), q3=self._z[2].copy())

    def known_acceleration(self, state) -> np.ndarray:
        """f_known(x) = -M^-1 (C q_dot + G) of the observer's model, (5,) for x (10,)."""
        return np.asarray(self._f_known(_as_vector(state, 2 * N_Q, "state"))).ravel()

    def disturbance_estimate(self) -> np.ndarray:
        """d_hat = q3_hat - f_known(q1_hat, q2_hat), (5,): the estimate of -M^-1 D (eq. 10 sign)
        plus whatever the nominal model gets wrong."""
        est = self.estimate
        return est.q3 - self.known_acceleration(est.state)


def _as_vector(value, n: int, what: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise InputError(f"{what}: expected {n} numbers, got {value!r}") from None
    if arr.shape != (n,):
        raise InputError(f"{what}: expected {n} numbers, got {arr.size}")
    if not np.isfinite(arr).all():
        raise InputError(f"{what}: non-finite value in {arr.tolist()}")
    return arr
