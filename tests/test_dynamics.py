"""The plant model against independent truths: mechanics, not the code's own numbers."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg

from ballbot_msgs_py.config import from_mapping
from ballbot_msgs_py.errors import ConfigError
from ballbot_sim.dynamics import BallbotModel, ModelParams, paper_disturbance

MODEL = BallbotModel()
RNG = np.random.default_rng(7)


def random_state(rng, tilt=0.6, speed=1.5):
    q = np.concatenate([rng.uniform(-3, 3, 2), rng.uniform(-tilt, tilt, 2), rng.uniform(-math.pi, math.pi, 1)])
    return np.concatenate([q, rng.uniform(-speed, speed, 5)])


def test_mass_matrix_symmetric_positive_definite_at_1000_states():
    for _ in range(1000):
        x = random_state(RNG, tilt=1.2)
        mass = MODEL.mass_matrix(x[:5])
        assert np.allclose(mass, mass.T, atol=1e-12)
        assert np.linalg.eigvalsh(mass).min() > 0


def test_mass_matrix_derivative_minus_twice_coriolis_is_skew():
    for _ in range(50):
        x = random_state(RNG)
        q, qd = x[:5], x[5:]
        h = 1e-6
        m_dot = (MODEL.mass_matrix(q + h * qd) - MODEL.mass_matrix(q - h * qd)) / (2 * h)
        n = m_dot - 2 * MODEL.coriolis_matrix(q, qd)
        assert np.allclose(n, -n.T, atol=1e-6)


def test_energy_conserved_over_10_s_of_free_falling():
    x = np.zeros(10)
    x[2], x[3], x[7], x[9] = 0.08, -0.05, 0.1, 0.4  # tilted, spinning: it falls and tumbles
    e0 = MODEL.energy(x)
    step = MODEL.integrator(1e-3, 100, "none")
    for _ in range(100):
        x = np.asarray(step(x, np.zeros(3), 0.0)).ravel()
    assert abs(x[2]) > 1.0 or abs(x[3]) > 1.0, "the robot should have fallen"
    assert abs(MODEL.energy(x) - e0) / abs(e0) < 1e-6


def test_power_balance_energy_rate_equals_wheel_power():
    for _ in range(20):
        x = random_state(RNG)
        u = RNG.uniform(-2, 2, 3)
        h = 1e-6
        x_dot = MODEL.xdot(x, u)
        e_rate = (MODEL.energy(x + h * x_dot) - MODEL.energy(x - h * x_dot)) / (2 * h)
        power = float(u @ MODEL.wheel_speeds(x))
        assert e_rate == pytest.approx(power, rel=1e-6, abs=1e-8)


def test_mapped_wheel_speeds_are_the_jacobian_times_the_rates_of_each_state():
    states = np.array([random_state(RNG) for _ in range(4)])      # (4, 10), one per row
    mapped = np.asarray(MODEL.wheel_speed_function(4)(states.T))  # (3, 4), one per column
    for k, x in enumerate(states):
        assert np.allclose(mapped[:, k], MODEL.wheel_jacobian(x[:5]) @ x[5:], atol=1e-12)
    assert np.allclose(np.asarray(MODEL.wheel_speed_function()(states[0])).ravel(),
                       MODEL.wheel_speeds(states[0]), atol=1e-12)


def test_generalized_force_is_wheel_jacobian_transpose():
    x = random_state(RNG)
    assert np.allclose(MODEL.input_matrix(x[:5]), MODEL.wheel_jacobian(x[:5]).T)


def test_equal_wheel_torques_yaw_the_body_without_moving_the_ball():
    x_dot = MODEL.xdot(np.zeros(10), np.array([1.0, 1.0, 1.0]))
    q_ddot = x_dot[5:]
    assert abs(q_ddot[4]) > 1.0
    assert np.allclose(q_ddot[:4], 0.0, atol=1e-12)


def planar_unstable_eigenvalue(p: ModelParams) -> float:
    """By hand: planar ballbot with M = [[a, b], [b, c]] in (x, tilt), gravity term m_a g l."""
    a = p.m_a + p.m_b + p.J_b / p.r_b ** 2
    b = p.m_a * p.l
    c = p.m_a * p.l ** 2 + p.J_a[0]
    return math.sqrt(a * p.m_a * p.g * p.l / (a * c - b * b))


def test_upright_is_unstable_and_matches_the_planar_pendulum():
    no_wheels = BallbotModel(ModelParams(J_c=1e-12))
    a_mat, _ = no_wheels.linearize()
    eig = np.linalg.eigvals(a_mat)
    assert eig.real.max() == pytest.approx(planar_unstable_eigenvalue(no_wheels.params), rel=1e-6)
    # Table 1 with the omniwheel inertia: unstable, and only slightly shifted.
    eig_table = np.linalg.eigvals(MODEL.linearize()[0]).real.max()
    hand = planar_unstable_eigenvalue(MODEL.params)
    assert eig_table > 0
    assert abs(eig_table - hand) / hand < 0.03
    assert 7.0 < eig_table < 7.5


def test_free_ball_rolls_and_linearization_has_yaw_integrator():
    a_mat, b_mat = MODEL.linearize()
    assert np.allclose(a_mat[:5, 5:], np.eye(5))
    assert np.allclose(a_mat[5:, 0:2], 0.0) and np.allclose(a_mat[5:, 4], 0.0)
    assert np.allclose(a_mat[9, :], 0.0)  # yaw: a double integrator driven only by torque
    assert np.linalg.matrix_rank(b_mat) == 3


def lqr_gain(model, q_weights, r_weight):
    a_mat, b_mat = model.linearize()
    p = scipy.linalg.solve_continuous_are(a_mat, b_mat, np.diag(q_weights), r_weight * np.eye(3))
    return np.linalg.solve(r_weight * np.eye(3), b_mat.T @ p)


def test_lqr_on_linearization_stabilizes_the_nonlinear_model_from_5_deg():
    gain = lqr_gain(MODEL, [10, 10, 100, 100, 10, 1, 1, 1, 1, 1], 1.0)
    x = np.zeros(10)
    x[2] = x[3] = math.radians(5.0)
    for _ in range(5000):
        u = -gain @ x
        x = MODEL.rk4_step(x, u, None, 1e-3)
    assert np.all(np.abs(x) < 1e-3)


def test_paper_disturbance_matches_eq_26():
    t = 0.0123
    d = paper_disturbance(t)
    assert d[0] == pytest.approx(5 * math.sin(20 * math.pi * t))
    assert d[4] == pytest.approx(0.55 * math.sin(90 * math.pi * t))


def test_disturbance_enters_with_the_sign_of_eq_10():
    q = np.zeros(5)
    d = np.array([1.0, 0, 0, 0, 0])
    q_ddot = MODEL.xdot(np.zeros(10), np.zeros(3), d)[5:]
    assert q_ddot == pytest.approx(-np.linalg.solve(MODEL.mass_matrix(q), d))


def test_integrator_matches_stepwise_rk4_with_stage_disturbance():
    x0 = random_state(RNG, tilt=0.2, speed=0.3)
    u = np.array([0.3, -0.2, 0.1])
    batched = np.asarray(MODEL.integrator(1e-3, 5, "paper")(x0, u, 0.25)).ravel()
    x = x0.copy()
    for k in range(5):
        t, dt = 0.25 + k * 1e-3, 1e-3
        f = lambda tt, xx: MODEL.xdot(xx, u, paper_disturbance(tt))  # noqa: E731
        k1 = f(t, x)
        k2 = f(t + dt / 2, x + dt / 2 * k1)
        k3 = f(t + dt / 2, x + dt / 2 * k2)
        k4 = f(t + dt, x + dt * k3)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    assert np.allclose(batched, x, atol=1e-12)


@pytest.mark.parametrize("key,value,needle", [
    ("m_a", -1.0, "m_a"), ("l", 0.0, "l"), ("J_a", [0.2, 0.2], "J_a"),
    ("m_b", "heavy", "m_b"), ("wheel_zenith_deg", 95.0, "wheel_zenith_deg"), ("mass", 1.0, "mass")])
def test_bad_model_parameters_are_refused_naming_the_key(key, value, needle):
    with pytest.raises(ConfigError, match=needle):
        from_mapping(ModelParams, {key: value}, "model")


def test_parametric_integrator_matches_the_model_it_is_given():
    """One compiled function for every plant: theta given at the call equals the plant built in."""
    from ballbot_sim.dynamics import ModelParams, parametric_integrator, plant_vector
    plant = ModelParams(m_a=4.36, l=0.43, J_a=(0.163, 0.17, 0.041), m_b=0.7)
    fixed = BallbotModel(plant).integrator(1e-3, 5, "paper")
    free = parametric_integrator(plant.wheel_zenith_deg, 1e-3, 5, "paper")
    rng = np.random.default_rng(3)
    for _ in range(20):
        x, u, t0 = 0.3 * rng.normal(size=10), rng.normal(size=3), rng.uniform(0.0, 10.0)
        np.testing.assert_allclose(np.asarray(free(x, u, t0, plant_vector(plant))).ravel(),
                                   np.asarray(fixed(x, u, t0)).ravel(), rtol=0, atol=1e-12)
    x0 = np.full(10, 0.1)
    nominal = np.asarray(free(x0, np.ones(3), 0.0, plant_vector(ModelParams()))).ravel()
    assert np.abs(nominal - np.asarray(fixed(x0, np.ones(3), 0.0)).ravel()).max() > 1e-6
