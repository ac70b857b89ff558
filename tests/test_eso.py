"""Pure tests of the Extended State Observer (:mod:`ballbot_control.eso.observer`).

Truths used: the characteristic polynomial of H (eq. 14) and Routh-Hurwitz; a direct numerical
integration of the continuous observer (scipy solve_ivp); the semigroup property of an exact
discretization; the true total disturbance f = -M^-1 (C qd + G) - M^-1 D of the simulated plant.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.integrate
import scipy.signal

from ballbot_control.errors import ConfigError, InputError
from ballbot_control.eso.observer import EsoConfig, ExtendedStateObserver, discretize
from ballbot_control.eso.sync import Arrival, CommandPairing, PairingConfig, SimClockFollower
from ballbot_msgs_py.codegen_cache import compiled
from ballbot_sim.dynamics import BallbotModel, ModelParams
from tests.bench_eso import closed_loop


@pytest.fixture(scope="module")
def model():
    return BallbotModel()


@pytest.fixture(scope="module")
def plant_step(model):
    return compiled(model.rk4_function)


# ---- configuration and Theorem 1 -------------------------------------------------------------
@pytest.mark.parametrize("alphas", [(1.0, 1.0, 2.0), (4.1, 8.1, -1.5), (-4.1, 8.1, 1.5),
                                    (4.1, 0.0, 1.5), (1.0, 2.0, 2.0)])
def test_non_hurwitz_gains_are_refused(alphas):
    a1, a2, a3 = alphas
    with pytest.raises(ConfigError, match="alpha"):
        EsoConfig(alpha_1=a1, alpha_2=a2, alpha_3=a3)


@pytest.mark.parametrize("field,value", [("epsilon", 0.0), ("epsilon", -0.01),
                                         ("sample_period", 0.0), ("measurement_hold", "cubic"),
                                         ("alpha_1", math.nan)])
def test_bad_config_names_the_field(field, value):
    with pytest.raises(ConfigError, match=field):
        EsoConfig(**{field: value})


def test_routh_hurwitz_boundary():
    # s^3 + a1 s^2 + a2 s + a3 is Hurwitz iff a1, a3 > 0 and a1 a2 > a3
    EsoConfig(alpha_1=1.0, alpha_2=2.0 + 1e-6, alpha_3=2.0)
    with pytest.raises(ConfigError):
        EsoConfig(alpha_1=1.0, alpha_2=2.0 - 1e-6, alpha_3=2.0)


def test_table1_poles():
    cfg = EsoConfig(epsilon=0.01)
    expected = np.roots([1.0, 4.1, 8.1, 1.5]) / 0.01
    assert np.allclose(np.sort_complex(cfg.poles()), np.sort_complex(expected))
    assert np.allclose(sorted(np.abs(cfg.poles())), [20.55, 270.2, 270.2], rtol=1e-3)
    # the default keeps Table 1's gains at twice the bandwidth (docs/SAFETY.md)
    assert np.allclose(np.sort_complex(EsoConfig().poles()), np.sort_complex(2.0 * expected))


# ---- discretization --------------------------------------------------------------------------
def _continuous(cfg, t_end, z0, y0, rate, v):
    e = cfg.epsilon
    a = np.array([cfg.alpha_1 / e, cfg.alpha_2 / e**2, cfg.alpha_3 / e**3])

    def rhs(t, z):
        err = y0 + rate * t - z[0]
        return [z[1] + a[0] * err, z[2] + a[1] * err + v, a[2] * err]

    sol = scipy.integrate.solve_ivp(rhs, (0.0, t_end), z0, method="Radau", rtol=1e-11, atol=1e-12)
    return sol.y[:, -1]


@pytest.mark.parametrize("dt", [0.001, 0.002, 0.005, 0.0137])
def test_discretization_matches_continuous_observer(dt):
    cfg = EsoConfig()
    disc = discretize(cfg, dt)
    z0 = np.array([0.1, -0.3, 2.0])
    y0, y1, v = 0.12, 0.125, 0.7
    z1 = disc.phi @ z0 + disc.g_y * y0 + disc.g_r * (y1 - y0) / dt + disc.g_v * v
    ref = _continuous(cfg, dt, z0, y0, (y1 - y0) / dt, v)
    assert np.allclose(z1, ref, rtol=1e-6, atol=1e-7 * np.abs(ref).max())


def test_discretization_is_exact_and_stable_at_any_period():
    cfg = EsoConfig()
    for dt in (1e-4, 2e-3, 0.02, 0.5):
        disc = discretize(cfg, dt)
        eig = np.linalg.eigvals(disc.phi)
        assert np.allclose(np.sort_complex(eig), np.sort_complex(np.exp(cfg.poles() * dt)),
                           atol=1e-9)
        assert np.max(np.abs(eig)) < 1.0
        # a constant measurement with no input is a fixed point: z = [y, 0, 0]
        fixed = np.array([0.3, 0.0, 0.0])
        assert np.allclose(disc.phi @ fixed + disc.g_y * 0.3, fixed, atol=1e-9)


def test_two_half_steps_equal_one_step_with_uneven_periods(model):
    """Semigroup property; also exercises the per-period cache (irregular stamps)."""
    cfg = EsoConfig()
    one = ExtendedStateObserver(model, cfg)
    two = ExtendedStateObserver(model, cfg)
    q0 = np.array([0.0, 0.0, 0.02, -0.01, 0.1])
    ramp = np.array([0.4, -0.2, 0.0, 0.0, 0.0])  # b(q) depends on the angles only
    u = np.array([0.3, -0.2, 0.1])
    for obs in (one, two):
        obs.update(q0, u)
        obs.update(q0 + ramp * 0.002, u, 0.002)
    one.update(q0 + ramp * 0.0057, u, 0.0037)
    two.update(q0 + ramp * 0.0041, u, 0.0021)
    two.update(q0 + ramp * 0.0057, u, 0.0016)
    a, b = one.estimate, two.estimate
    for x, y in ((a.q1, b.q1), (a.q2, b.q2), (a.q3, b.q3)):
        assert np.allclose(x, y, rtol=1e-8, atol=1e-9)
    assert {round(p, 6) for p in two.cached_periods} >= {0.002, 0.0021, 0.0016}


# ---- initialization and input checks ---------------------------------------------------------
def test_first_measurement_initializes_with_zero_velocity_and_disturbance(model):
    obs = ExtendedStateObserver(model)
    q = np.array([1.0, -2.0, 0.05, -0.03, 0.7])
    est = obs.update(q, np.array([1.0, 1.0, 1.0]))
    assert np.array_equal(est.q1, q)
    assert np.array_equal(est.q2, np.zeros(5)) and np.array_equal(est.q3, np.zeros(5))


def test_non_finite_inputs_are_refused_and_leave_the_state(model):
    obs = ExtendedStateObserver(model)
    obs.update(np.zeros(5), np.zeros(3))
    before = obs.estimate
    with pytest.raises(InputError):
        obs.update([0, 0, math.nan, 0, 0], np.zeros(3))
    with pytest.raises(InputError):
        obs.update(np.zeros(5), [0, math.inf, 0])
    with pytest.raises(InputError):
        obs.update(np.zeros(5), np.zeros(3), dt=0.0)
    with pytest.raises(InputError):
        obs.update(np.zeros(4), np.zeros(3))
    assert np.array_equal(obs.estimate.q1, before.q1)
    assert np.array_equal(obs.estimate.q2, before.q2)


# ---- convergence to the total disturbance ----------------------------------------------------
def _open_loop(model, plant_step, x0, u, d, duration, period=0.002, epsilon=EsoConfig.epsilon):
    obs = ExtendedStateObserver(model, EsoConfig(sample_period=period, epsilon=epsilon))
    x = np.asarray(x0, dtype=float)
    obs.update(x[:5], u)
    rows = []
    for _ in range(int(round(duration / period))):
        for _ in range(2):
            x = np.asarray(plant_step(x, u, d, period / 2)).ravel()
        est = obs.update(x[:5], u)
        f_true = model.known_acceleration(x) - np.linalg.solve(model.mass_matrix(x[:5]), d)
        rows.append((x, est, f_true))
    return obs, rows


def test_q3_converges_to_constant_total_disturbance(model, plant_step):
    """Open loop, upright, constant yaw disturbance and yaw torque: f is exactly constant."""
    d = np.array([0.0, 0.0, 0.0, 0.0, 0.2])
    u = np.array([0.05, 0.05, 0.05])  # equal torques yaw the body, nothing else
    # Table 1's bandwidth: the ripple bound below is worked out for it
    obs, rows = _open_loop(model, plant_step, np.zeros(10), u, d, 1.2, epsilon=0.01)
    x, est, f_true = rows[-1]
    assert abs(f_true[4]) > 0.5 and np.allclose(f_true[:4], 0.0, atol=1e-9)
    # converged (slow pole 20.5 rad/s, 1.2 s = 25 time constants) up to the FOH ripple: the
    # piecewise-linear hold of a parabola is an impulse train of accelerations, whose
    # low-passed value at the sample instants differs from f by ~3e-5 relative at 2 ms
    # (twice the bandwidth lets more of it through: 4.7e-4 at the default epsilon, measured)
    assert np.allclose(est.q3, f_true, atol=1e-4 * abs(f_true[4]))
    assert np.allclose(est.q2, x[5:], atol=1e-6)
    # d_hat is the external part -M^-1 D (eq. 10 sign)
    assert np.allclose(obs.disturbance_estimate(), -np.linalg.solve(model.mass_matrix(x[:5]), d),
                       atol=1e-4 * abs(f_true[4]))


def test_q3_tracks_total_disturbance_while_falling(model, plant_step):
    """Open loop with a constant external D on every coordinate; the body falls, so f drifts.

    Truth: with b(q) u known, the linear ESO maps f to q3_hat through
    G(s) = a3 / ((eps s)^3 + a1 (eps s)^2 + a2 eps s + a3), from rest (q_dot(0) = 0 and
    q2_hat(0) = q3_hat(0) = 0). Filtering the true f(t) of the plant with G must give q3_hat.
    """
    d = np.array([0.8, -0.5, 0.1, -0.15, 0.05])
    x0 = np.zeros(10)
    x0[2] = math.radians(1.0)
    _, rows = _open_loop(model, plant_step, x0, np.array([0.2, -0.1, 0.0]), d, 0.5)
    cfg = EsoConfig()
    e = cfg.epsilon
    g = scipy.signal.lti([cfg.alpha_3], [e**3, cfg.alpha_1 * e**2, cfg.alpha_2 * e, cfg.alpha_3])
    t = 0.002 * np.arange(len(rows) + 1)
    f_true = np.array([model.known_acceleration(x0) - np.linalg.solve(model.mass_matrix(x0[:5]), d)]
                      + [f for _, _, f in rows])
    q3 = np.array([np.zeros(5)] + [est.q3 for _, est, _ in rows])
    scale = np.abs(f_true).max(axis=0)
    assert scale.min() > 0.5  # every coordinate sees a sizeable disturbance
    lag_free = np.abs(q3 - f_true)[50:].max(axis=0)
    for j in range(5):
        _, filtered, _ = scipy.signal.lsim(g, f_true[:, j], t)
        err = np.abs(q3[:, j] - filtered).max()
        assert err < 0.01 * scale[j], (j, err, scale[j])
        assert err < 0.2 * lag_free[j]  # the filter explains (much) more than "q3 = f"
    q_err = np.array([est.q1 - x[:5] for x, est, _ in rows[50:]])
    assert np.abs(q_err).max() < 1e-3


# ---- closed loop with D(t) of eq. (26) ---------------------------------------------------------
def test_closed_loop_paper_disturbance_tilt_rms_below_0p2_deg(record_property):
    result = closed_loop(duration=2.0, measurement_rate=500.0, hold="foh", feedback="estimate")
    rms = result.rms(t_from=0.5)
    record_property("eso_rms", rms)
    print(f"\nclosed loop, D(t) eq. 26, LQR on the estimate: {rms}")
    assert rms["tilt_rms_deg"] < 0.2
    assert rms["tilt_rate_rms_deg_s"] < 5.0
    assert rms["max_true_tilt_deg"] < 2.0  # the loop is stable


def test_mismatched_plant_gives_bounded_error(record_property):
    mismatch = ModelParams().replace(m_a=4.65 * 1.2, l=0.5 * 1.1)
    result = closed_loop(duration=2.0, measurement_rate=500.0, plant_params=mismatch)
    rms = result.rms(t_from=0.5)
    record_property("eso_mismatch_rms", rms)
    print(f"\nclosed loop, +20% m_a, +10% l: {rms}")
    assert rms["tilt_rms_deg"] < 0.2 and rms["max_tilt_err_deg"] < 1.0
    assert rms["max_true_tilt_deg"] < 2.0
    # the error does not grow: the last half-second is no worse than the first after transients
    late = result.rms(t_from=1.5)["max_tilt_err_deg"]
    assert late < 2.0 * rms["max_tilt_err_deg"]


# ---- pairing measurements with commands (lockstep items 2-3) ------------------------------
MS = 1_000_000


def test_lockstep_holds_measurement_until_the_control_instant_command():
    pairing = CommandPairing(PairingConfig(control_period_ns=20 * MS, mode="lockstep"))
    assert pairing.add_measurement(0, np.zeros(5)) is Arrival.QUEUED
    first = pairing.pop_ready()
    assert [s.stamp_ns for s in first] == [0] and first[0].dt_ns == 0  # initialization
    for t in (2, 4):
        assert pairing.add_measurement(t * MS, np.full(5, t)) is Arrival.QUEUED
    assert pairing.pop_ready() == []  # needs the command stamped 0
    assert pairing.pending == 2
    assert pairing.add_command(0, [1.0, 2.0, 3.0])
    ready = pairing.pop_ready()
    assert [(s.stamp_ns, s.dt_ns, s.command_stamp_ns) for s in ready] == [(2 * MS, 2 * MS, 0),
                                                                          (4 * MS, 2 * MS, 0)]
    assert np.array_equal(ready[0].u, [1.0, 2.0, 3.0])


def test_measurement_at_control_instant_uses_the_previous_command():
    pairing = CommandPairing(PairingConfig(control_period_ns=20 * MS, torque_limit=5.0))
    pairing.add_measurement(0, np.zeros(5))
    pairing.pop_ready()
    pairing.add_command(0, [9.0, -9.0, 1.0])   # saturated to +-5
    pairing.add_command(20 * MS, [0.5, 0.5, 0.5])
    pairing.add_measurement(20 * MS, np.zeros(5))
    pairing.add_measurement(22 * MS, np.zeros(5))
    at20, at22 = pairing.pop_ready()
    assert at20.command_stamp_ns == 0 and np.array_equal(at20.u, [5.0, -5.0, 1.0])
    assert at22.command_stamp_ns == 20 * MS and np.array_equal(at22.u, [0.5, 0.5, 0.5])
    # measurement at 42 ms needs the command of 40 ms; 20 ms is not enough
    pairing.add_measurement(42 * MS, np.zeros(5))
    assert pairing.pop_ready() == []


def test_resend_duplicate_and_out_of_order_are_classified():
    pairing = CommandPairing(PairingConfig(control_period_ns=20 * MS))
    pairing.add_measurement(0, np.zeros(5))
    pairing.pop_ready()
    assert pairing.add_measurement(0, np.zeros(5)) is Arrival.RESEND
    pairing.add_measurement(6 * MS, np.zeros(5))
    assert pairing.add_measurement(6 * MS, np.zeros(5)) is Arrival.DUPLICATE_PENDING
    assert pairing.add_measurement(4 * MS, np.zeros(5)) is Arrival.OUT_OF_ORDER
    assert pairing.add_command(0, np.zeros(3))
    assert not pairing.add_command(0, np.ones(3))        # controller resend: ignored
    assert pairing.add_command(20 * MS, np.ones(3))
    assert not pairing.add_command(10 * MS, np.ones(3))  # out of order
    assert [s.stamp_ns for s in pairing.pop_ready()] == [6 * MS]


def test_realtime_mode_never_waits_and_uses_zero_before_any_command():
    pairing = CommandPairing(PairingConfig(control_period_ns=20 * MS, mode="realtime"))
    for t in (0, 3, 41):
        pairing.add_measurement(t * MS, np.zeros(5))
    samples = pairing.pop_ready()
    assert [(s.stamp_ns, s.dt_ns) for s in samples] == [(0, 0), (3 * MS, 3 * MS), (41 * MS, 38 * MS)]
    assert all(s.command_stamp_ns is None and not s.u.any() for s in samples)


def _relayed_run(measurement_delay_ms: float, use_clock: bool):
    """A real-time timeline in sim = wall time [ms]: the plant steps every 5 ms, integrating
    (t - 5, t] at wall t with the newest command received by then (sim_node's real-time loop);
    /clock every 10 ms, 0.3 ms in transit; the command answering t_k = 0, 20, ... (value
    0.1 (k + 1) N m) reaches the plant and the observer at t_k + 8 ms + the measurement delay;
    measurements reach the observer ``measurement_delay_ms`` late. Returns (paired u, the
    plant's u) per measurement.
    """
    pairing = CommandPairing(PairingConfig(control_period_ns=20 * MS, mode="realtime"))
    follower = SimClockFollower(20 * MS, 5 * MS)
    events = [(t + 0.3, 0, t) for t in range(0, 400, 10)]                       # /clock
    arrivals = [(k * 20 + 8.0 + measurement_delay_ms + 0.7 * (k % 3), k) for k in range(19)]
    events += [(a, 1, k) for a, k in arrivals]                                  # commands
    events += [(t + measurement_delay_ms, 2, t) for t in range(0, 400, 5)]      # measurements
    paired, truth = [], []
    for wall, kind, value in sorted(events):
        wall_ns = int(round(wall * MS))
        if kind == 0:
            follower.observe(value * MS, wall_ns)
        elif kind == 1:
            in_force = follower.in_force(wall_ns) if use_clock else None
            assert pairing.add_command(value * 20 * MS, [0.1 * (value + 1)] * 3, in_force)
        else:
            pairing.add_measurement(value * MS, np.zeros(5))
            for sample in pairing.pop_ready():
                if sample.dt_ns:
                    paired.append(sample.u[0])
                    received = [0.1 * (k + 1) for a, k in arrivals if a <= sample.stamp_ns / MS]
                    truth.append(received[-1] if received else 0.0)
    return np.array(paired), np.array(truth)


@pytest.mark.parametrize("measurement_delay_ms", [0.5, 20.0])
def test_realtime_pairs_each_measurement_with_the_torque_the_plant_applied(measurement_delay_ms):
    """With /clock the observer gets the plant's own torque for every step, whether the
    measurements come at once or 20 ms late; by stamps alone a 20 ms delay pairs most steps
    with a command the plant had not yet received (the fall of docs/RELIABILITY.md)."""
    paired, truth = _relayed_run(measurement_delay_ms, use_clock=True)
    assert len(paired) == 79 and np.array_equal(paired, truth)
    by_stamp, truth = _relayed_run(measurement_delay_ms, use_clock=False)
    wrong = int(np.sum(by_stamp != truth))
    if measurement_delay_ms > 5:
        assert wrong > len(truth) // 2
    else:
        assert wrong == 0


def test_sim_clock_follower_extrapolates_at_most_its_limit():
    follower = SimClockFollower(10 * MS, 5 * MS)
    assert follower.now(0) is None and follower.in_force(0) is None
    follower.observe(100 * MS, 1_000 * MS)
    assert follower.now(1_003 * MS) == 103 * MS
    assert follower.in_force(1_003 * MS) == 100 * MS   # the step (100, 105] it is applied over
    assert follower.in_force(1_006 * MS) == 105 * MS
    assert follower.now(1_050 * MS) == 110 * MS         # a stalled sim is not run ahead of
    follower.observe(90 * MS, 1_060 * MS)               # an older clock changes nothing
    assert follower.now(1_060 * MS) == 110 * MS
    follower.observe(110 * MS, 1_061 * MS)
    assert follower.now(1_062 * MS) == 111 * MS


def test_a_realtime_command_is_never_in_force_before_its_stamp_and_the_newest_wins_a_step():
    pairing = CommandPairing(PairingConfig(control_period_ns=20 * MS, mode="realtime"))
    pairing.add_measurement(0, np.zeros(5))
    pairing.pop_ready()
    assert pairing.add_command(20 * MS, np.ones(3), in_force_ns=10 * MS)   # clock behind
    assert pairing.add_command(40 * MS, np.full(3, 2.0), in_force_ns=60 * MS)  # arrived late
    assert pairing.add_command(60 * MS, np.full(3, 3.0), in_force_ns=60 * MS)  # same step
    assert pairing.latest_command_ns == 60 * MS
    assert not pairing.add_command(60 * MS, np.zeros(3), in_force_ns=70 * MS)  # resend
    for t in (20, 25, 60, 65):
        pairing.add_measurement(t * MS, np.zeros(5))
    at20, at25, at60, at65 = pairing.pop_ready()
    assert at20.command_stamp_ns is None and not at20.u.any()
    assert at25.command_stamp_ns == 20 * MS and np.array_equal(at25.u, np.ones(3))
    assert at60.command_stamp_ns == 20 * MS and np.array_equal(at60.u, np.ones(3))
    assert at65.command_stamp_ns == 60 * MS and np.array_equal(at65.u, np.full(3, 3.0))


def test_bounded_queue_overflows():
    pairing = CommandPairing(PairingConfig(control_period_ns=20 * MS, max_pending=3))
    pairing.add_measurement(0, np.zeros(5))
    pairing.pop_ready()
    for t in (2, 4, 6):
        assert pairing.add_measurement(t * MS, np.zeros(5)) is Arrival.QUEUED
    assert pairing.add_measurement(8 * MS, np.zeros(5)) is Arrival.OVERFLOW
