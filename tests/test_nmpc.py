"""NMPC core (pure, in-process): LQR equivalence, stabilization, avoidance, fallbacks, paper runs.

The plant is the model's own RK4 integrator at 1 ms (tests/nmpc_closed_loop.py); the controller
sees the true state every 20 ms.
"""

from __future__ import annotations

import numpy as np
import pytest

from ballbot_control.nmpc.controller import Nmpc, NmpcConfig, StateEstimate
from ballbot_control.nmpc.fallback import SHIFTED_PLAN_MAX_S
from ballbot_control.reference.trajectory import HoldPosition, from_waypoints
from ballbot_msgs_py.errors import ConfigError
from ballbot_sim.dynamics import BallbotModel
from tests import nmpc_closed_loop as cl

MODEL = BallbotModel()
UNBOUNDED = dict(use_cbf=False, torque_limit=1e3, tilt_limit_deg=89.0)


@pytest.fixture(scope="module")
def free_controller():
    return Nmpc(NmpcConfig(**UNBOUNDED), MODEL)


def test_first_control_matches_discrete_lqr_near_upright():
    # Unconstrained, terminal cost = DARE solution, equal intervals: the linear-quadratic part
    # of the NMPC is exactly the infinite-horizon LQR of the RK4 linearization, so u_0 = -K x up
    # to the model's nonlinearity, O(phi^2) ~ 1e-3 relative at 2 deg, and the QP tolerance.
    # (The default's short first interval poses a different, finer problem, and the torque-rate
    # term ties u_0 to the last command, which the LQR has no notion of.)
    uniform = Nmpc(NmpcConfig(**UNBOUNDED, short_first_interval=False, torque_rate_weight=0.0),
                   MODEL)
    for x in (np.r_[0, 0, 0, np.radians(2), 0, 0, 0, 0, 0, 0],
              np.r_[0.05, -0.03, np.radians(-1.5), 0, 0, 0.1, 0, 0, 0.2, 0]):
        uniform.reset()
        res = uniform.step(StateEstimate(0, x), HoldPosition([0.0, 0.0]))
        u_lqr = -uniform.k_lqr @ x
        assert res.success and res.fallback == "none"
        np.testing.assert_allclose(res.u, u_lqr, rtol=0, atol=1e-2 * np.abs(u_lqr).max())


def test_torque_rate_weight_pulls_the_first_torque_to_the_last_command():
    # the unconstrained QP's u_0 moves from the LQR's answer towards the command sent last
    # period as the weight grows: a strictly shrinking distance, near zero at a large weight
    x = np.r_[0, 0, 0, np.radians(2), 0, 0, 0, 0, 0, 0]
    u_prev = np.array([1.0, -0.5, 0.25])
    distances = []
    for weight in (0.0, 0.02, 0.2, 2.0, 200.0):
        ctrl = Nmpc(NmpcConfig(**UNBOUNDED, torque_rate_weight=weight), MODEL)
        ctrl.u_last = u_prev.copy()
        res = ctrl.step(StateEstimate(0, x), HoldPosition([0.0, 0.0]))
        assert res.success
        distances.append(float(np.linalg.norm(res.u - u_prev)))
    assert all(a > b for a, b in zip(distances, distances[1:])), distances
    assert distances[-1] < 0.02 * distances[0], distances


def test_stabilizes_nonlinear_model_from_five_degrees(free_controller):
    free_controller.reset()
    x0 = np.zeros(10)
    x0[3] = np.radians(5.0)
    out = cl.run(free_controller, MODEL, x0, HoldPosition([0.0, 0.0]), [], 4.0, "none")
    assert np.degrees(np.max(np.abs(out["x"][-1, 2:4]))) < 0.2
    assert np.hypot(*out["x"][-1, 0:2]) < 0.02
    assert out["fallback_count"] == 0


def test_kept_warm_up_starts_warm_and_still_stabilizes():
    # real time keeps the warm-up solution: the first step runs 1 SQP iteration, not 30
    ctrl = Nmpc(NmpcConfig(**UNBOUNDED), MODEL)
    ctrl.warm_up(keep=True)
    x0 = np.zeros(10)
    x0[3] = np.radians(5.0)
    first = ctrl.step(StateEstimate(0, x0), HoldPosition([0.0, 0.0]))
    assert first.success and first.iterations == 1
    ctrl.warm_up(keep=True)
    out = cl.run(ctrl, MODEL, x0, HoldPosition([0.0, 0.0]), [], 4.0, "none")
    assert np.degrees(np.max(np.abs(out["x"][-1, 2:4]))) < 0.2
    assert out["fallback_count"] == 0
    cold = Nmpc(NmpcConfig(**UNBOUNDED), MODEL)
    cold.warm_up()
    assert cold.step(StateEstimate(0, x0), HoldPosition([0.0, 0.0])).iterations > 1


def test_single_static_obstacle_on_the_path_is_avoided():
    ctrl = Nmpc(NmpcConfig(), MODEL)
    ref = from_waypoints([[0.0, 0.0], [2.0, 0.0]], 0.3)
    obstacle = ((1.0, 0.05), (0.0, 0.0), 0.2)      # centre 5 cm off the path
    no_cbf = cl.run(Nmpc(NmpcConfig(use_cbf=False), MODEL), MODEL, np.zeros(10), ref,
                    [obstacle], 9.0, "none")
    assert no_cbf["min_clearance"] < -0.1           # the path itself collides
    out = cl.run(ctrl, MODEL, np.zeros(10), ref, [obstacle], 9.0, "none")
    assert out["min_clearance"] >= 0.0
    assert np.hypot(out["x"][-1, 0] - 2.0, out["x"][-1, 1]) < 0.1
    assert out["fallback_count"] == 0


def test_obstacle_count_changes_without_rebuild():
    ctrl = Nmpc(NmpcConfig(max_obstacles=3), MODEL)
    solver = ctrl.solver
    from ballbot_msgs_py.obstacle_markers import ObstacleEstimate
    ref = HoldPosition([0.0, 0.0])
    for k, count in enumerate((0, 1, 10, 2, 40)):
        obs = [ObstacleEstimate(i, (0.6 + 0.1 * i, 0.3), (0, 0), 0.1, 0) for i in range(count)]
        res = ctrl.step(StateEstimate(k * 20_000_000, np.zeros(10)), ref, obs)
        assert res.active_obstacles == min(count, 3) and res.success
        assert ctrl.solver is solver
        if count:
            assert res.min_h > 0.0 and res.slack_max < 1e-6
        else:
            assert res.min_h == np.inf


def test_forced_failure_falls_back_to_shifted_plan_then_lqr():
    ctrl = Nmpc(NmpcConfig(), MODEL)
    x = np.zeros(10)
    x[2] = np.radians(3.0)
    res = ctrl.step(StateEstimate(0, x), HoldPosition([0.0, 0.0]))
    assert res.success
    # from now on every solve is "late": time budget 0
    object.__setattr__(ctrl, "config", ctrl.config.replace(time_budget=0.0))
    f = cl.plant(MODEL, "none")
    kinds = []
    # 4 s: 0.2 s of the shifted plan (SHIFTED_PLAN_MAX_S), then 3.8 s of the LQR
    for k in range(1, 200):
        x = np.asarray(f(x, res.u, 0.0)).ravel()
        res = ctrl.step(StateEstimate(k * 20_000_000, x), HoldPosition([0.0, 0.0]))
        assert np.all(np.isfinite(res.u)) and np.all(np.abs(res.u) <= 5.0)
        assert not res.success
        kinds.append(res.fallback)
    # the plan is replayed for SHIFTED_PLAN_MAX_S / 20 ms control periods (k = 1 .. that - 1)
    covered = int(round(SHIFTED_PLAN_MAX_S / 0.02)) - 1
    assert kinds[:covered] == ["shifted"] * covered and set(kinds[covered:]) == {"lqr"}
    assert res.fallback_count == 199
    assert np.degrees(np.max(np.abs(x[2:4]))) < 1.0           # the LQR holds balance
    assert np.hypot(x[5], x[6]) < 0.05                        # and brakes


def test_non_finite_estimate_gives_finite_torque_and_counts():
    ctrl = Nmpc(NmpcConfig(solver="sqp_rti", sqp_iterations=0, initial_sqp_iterations=0), MODEL)
    res = ctrl.step(StateEstimate(0, np.zeros(10)), HoldPosition([0, 0]))
    assert res.fallback == "lqr" and res.fallback_count == 1 and np.all(res.u == 0.0)
    bad = np.full(10, np.nan)
    res = ctrl.step(StateEstimate(20_000_000, bad), HoldPosition([0, 0]))
    assert np.all(np.isfinite(res.u)) and res.fallback_count == 2


def test_config_errors_name_the_field():
    from ballbot_msgs_py.config import from_mapping
    with pytest.raises(ConfigError, match="step"):
        NmpcConfig(horizon=0.5, step=0.03)
    with pytest.raises(ConfigError, match="solver"):
        from_mapping(NmpcConfig, {"solver": "magic"})
    with pytest.raises(ConfigError, match="qp_solver"):
        NmpcConfig(qp_solver="nope")


@pytest.mark.slow
def test_ipopt_reference_agrees_with_rti_on_one_step():
    x = np.r_[0.1, 0, 0, np.radians(3), 0, 0, 0, 0, 0, 0]
    ref = from_waypoints([[0.0, 0.0], [3.0, 3.0]], 0.3536)
    u = {}
    for solver in ("ipopt", "sqp_rti"):
        ctrl = Nmpc(NmpcConfig(solver=solver), MODEL)
        res = ctrl.step(StateEstimate(0, x), ref, [])
        assert res.success, res.status
        u[solver] = res.u
    np.testing.assert_allclose(u["sqp_rti"], u["ipopt"], atol=1e-3)


@pytest.mark.parametrize("qp_solver", ["hpipm"])
def test_stage_wise_qp_gives_the_same_steps_as_the_default_layout(qp_solver):
    # the same QP laid out stage by stage (nmpc.rti_staged: tilt rows moved onto their stage,
    # x_0 fixed by bounds) must give the same torques, with an obstacle and tilt active
    x = np.r_[0.1, 0, 0, np.radians(3), 0, 0.2, 0, 0, 0, 0]
    ref = from_waypoints([[0.0, 0.0], [3.0, 3.0]], 0.3536)
    obstacle = [cl.ObstacleEstimate(0, np.array([0.45, 0.3]), np.zeros(2), 0.2, 0)]
    steps = {}
    for name in ("piqp", qp_solver):
        ctrl = Nmpc(NmpcConfig(qp_solver=name), MODEL)
        out = []
        for k in range(3):
            res = ctrl.step(StateEstimate(k * cl.CONTROL_NS, x), ref, obstacle)
            assert res.success and res.fallback == "none", (name, res.status)
            out.append(res.u)
        steps[name] = np.array(out)
    np.testing.assert_allclose(steps[qp_solver], steps["piqp"], atol=2e-4)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["paper_static", "paper_moving"])
def test_paper_scenarios_in_process(name):
    out = cl.paper(name, NmpcConfig(), MODEL)
    assert out["min_clearance"] >= 0.0
    assert out["final_error"] < 0.1
    assert out["peak_tilt_deg"] < 20.0
    assert out["fallback_count"] == 0


@pytest.mark.slow
def test_paper_static_collides_without_cbf():
    out = cl.paper("paper_static", NmpcConfig(use_cbf=False), MODEL)
    assert out["min_clearance"] < 0.0


def test_disturbance_filter_is_a_first_order_low_pass_from_zero(free_controller):
    # d_f(k) = d (1 - exp(-k T / tau)) for a constant d from a zero start, the exact step response
    # of a first-order lag sampled every T = 20 ms; a repeated stamp does not advance it
    free_controller.reset()
    d = np.array([1.0, -2.0, 0.5, 0.0, 3.0])
    tau = free_controller.config.disturbance_filter
    assert tau > 0.0
    for k in range(1, 6):
        got = free_controller.filter_disturbance(d, k * 20_000_000)
        np.testing.assert_allclose(got, d * (1.0 - np.exp(-k * 0.02 / tau)), rtol=1e-12)
    again = free_controller.filter_disturbance(d, 5 * 20_000_000)
    np.testing.assert_allclose(again, got, rtol=0, atol=0)
    free_controller.reset()
    np.testing.assert_allclose(free_controller.filter_disturbance(d, 20_000_000),
                               d * (1.0 - np.exp(-0.02 / tau)), rtol=1e-12)
    raw = Nmpc(NmpcConfig(**UNBOUNDED, disturbance_filter=0.0), MODEL)
    np.testing.assert_array_equal(raw.filter_disturbance(d, 20_000_000), d)


def test_speed_margin_must_stay_below_the_limit():
    with pytest.raises(ConfigError, match="speed_margin"):
        NmpcConfig(speed_limit=1.0, speed_margin=1.0)
    from ballbot_control.nmpc.solvers import soft_rows
    _, _, lb, ub = soft_rows(NmpcConfig(speed_limit=1.0, speed_margin=0.1))
    assert np.isclose(ub[4], 0.9 * np.cos(np.pi / 8.0)) and np.isclose(lb[5], -ub[4])


def test_body_rate_rows_bound_the_plan_and_keep_a_swept_robot_up():
    # An obstacle of radius 0.6 m swept at 3 m/s through the robot at rest (the forced
    # infeasibility of test_faults_nodes), in-process with the ESO in the loop: without the
    # body-rate rows the one-iteration plans spin the body and the robot falls (115 deg,
    # plans at 203 rad/s, measured); with them (the default, 5 rad/s) it stays within 20 deg and every plan's body
    # rates stay within the limit plus what the soft rows' slack admits.
    from ballbot_control.nmpc.solvers import soft_rows
    coef, slack_coef, lb, ub = soft_rows(NmpcConfig(body_rate_limit=5.0))
    rate_rows = np.flatnonzero(np.isin(np.argmax(np.abs(coef), axis=1), (7, 8, 9)))
    bounds = np.where(np.isfinite(ub[rate_rows]), ub[rate_rows], -lb[rate_rows])
    assert rate_rows.size == 6 and np.allclose(bounds, 5.0)
    assert slack_coef.shape[1] == 3 and np.all(slack_coef[rate_rows, 2] != 0)
    assert soft_rows(NmpcConfig(body_rate_limit=0.0))[1].shape[1] == 2

    from tests.eso_closed_loop import swept_robot_run
    bounded = swept_robot_run(NmpcConfig())
    assert bounded["tilt_deg"] < 20.0, bounded
    assert bounded["max_plan_rate"] < 5.0 + 1.0, bounded
    free = swept_robot_run(NmpcConfig(body_rate_limit=0.0))
    assert free["tilt_deg"] > 20.0 or free["fell"], free


def test_latency_prediction_is_the_models_rk4_step_plus_the_disturbance(free_controller):
    """``predict`` (compiled, through buffers) against the model's interpreted RK4 step with the
    last command held and ``d_hat`` integrated as a constant acceleration; and the compiled
    known acceleration against the model's own."""
    rng = np.random.default_rng(11)
    for _ in range(10):
        x0 = rng.normal(scale=0.1, size=10)
        d_hat = rng.normal(scale=0.3, size=5)
        delay = float(rng.uniform(0.001, 0.01))
        free_controller.u_last = rng.normal(scale=1.0, size=3)
        expected = MODEL.rk4_step(x0, free_controller.u_last, None, delay)
        expected[:5] += 0.5 * delay ** 2 * d_hat
        expected[5:] += delay * d_hat
        np.testing.assert_allclose(free_controller.predict(x0, d_hat, delay), expected,
                                   rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(free_controller.known_acceleration(x0),
                                   MODEL.known_acceleration(x0), rtol=1e-12, atol=1e-14)
    free_controller.u_last = np.zeros(3)
