"""The simulator's pure core: config validation, the integer-ns grid, stepping and saturation."""

from __future__ import annotations

import numpy as np
import pytest

from ballbot_msgs_py.config import from_mapping
from ballbot_msgs_py.errors import ConfigError
from ballbot_sim.dynamics import BallbotModel, paper_disturbance
from ballbot_sim.sim_core import SimConfig, SimCore, period_ns, saturate


@pytest.fixture(scope="module")
def core_none():
    return SimCore(SimConfig(disturbance="none", measurement_rate=500.0,
                             initial_state=(0.1, -0.2, 0.05, -0.03, 0.2)))


def test_defaults_give_the_contract_grid():
    c = SimConfig()
    assert (c.integration_period_ns, c.measurement_period_ns, c.control_period_ns,
            c.ground_truth_period_ns, c.clock_period_ns) == (
                1_000_000, 5_000_000, 20_000_000, 10_000_000, 10_000_000)


def test_clock_ticks_at_every_control_instant_and_no_faster_than_its_rate():
    core = SimCore(SimConfig(disturbance="none", clock_rate=100.0))
    ticks = [t for t in range(0, 40_000_001, core.meas_ns) if core.is_clock_instant(t)]
    assert ticks == list(range(0, 40_000_001, 10_000_000))
    assert all(core.is_clock_instant(t) for t in range(0, 200_000_001, core.ctrl_ns))


@pytest.mark.parametrize("mapping, key", [
    ({"control_rate": 0.0}, "control_rate"),
    ({"control_rate": 30.0}, "control_rate"),          # 33333333.3 ns
    ({"control_rate": 400.0}, "control_rate"),         # 2.5 ms, not a multiple of 2 ms
    ({"measurement_rate": 300.0}, "measurement_rate"),
    ({"integration_rate": -1.0}, "integration_rate"),
    ({"ground_truth_rate": 300.0}, "ground_truth_rate"),
    ({"clock_rate": 40.0}, "clock_rate"),              # 25 ms does not divide the 20 ms period
    ({"clock_rate": 250.0}, "clock_rate"),             # 4 ms, not a multiple of 5 ms
    ({"mode": "fast"}, "mode"),
    ({"disturbance": "wind"}, "disturbance"),
    ({"torque_limit": 0.0}, "torque_limit"),
    ({"duration": 0.03}, "duration"),
    ({"duration": -1.0}, "duration"),
    ({"initial_state": [0.0] * 4}, "initial_state"),
    ({"robot_namespaces": ["a", "a"]}, "robot_namespaces"),
    ({"robot_namespaces": ["1bad"]}, "robot_namespaces"),
    ({"robot_namespaces": ["a", "b"], "initial_states": [0.0] * 5}, "initial_states"),
    ({"model": {"m_a": -1.0}}, "model.m_a"),
    ({"bogus": 1}, "bogus"),
    ({"resend_timeout": 0.0}, "resend_timeout"),
])
def test_bad_config_names_the_field(mapping, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        from_mapping(SimConfig, mapping, "sim_node")


def test_several_robots_initial_states():
    c = from_mapping(SimConfig, {"robot_namespaces": ["r1", "r2"],
                                 "initial_states": [1, 2, 0.1, 0, 0, 3, 4, 0, 0.2, 0]})
    x0 = c.initial_states_array()
    assert x0.shape == (2, 10) and x0[1, :5].tolist() == [3, 4, 0, 0.2, 0]
    assert not x0[:, 5:].any()


def test_saturation():
    u, clipped = saturate(np.array([1.0, -20.0, 5.0]), 5.0)
    assert u.tolist() == [1.0, -5.0, 5.0] and clipped
    assert saturate(np.array([5.0, -5.0, 0.0]), 5.0)[1] is False


def test_control_period_equals_model_rk4_steps(core_none):
    model = BallbotModel()
    core = SimCore(core_none.config, integrators=(core_none._f_meas, core_none._f_ctrl))
    u = np.array([0.3, -0.2, 0.1])
    core.apply(0, u)
    x = core.x[0].copy()
    times, states = core.advance_control_period()
    assert times.tolist() == list(range(2_000_000, 20_000_001, 2_000_000))
    for j in range(10):
        for _ in range(2):
            x = model.rk4_step(x, u, None, 1e-3)
        np.testing.assert_allclose(states[j, 0], x, rtol=0, atol=1e-12)
    assert core.t_ns == 20_000_000 and core.steps == 20


def test_control_period_equals_measurement_steps_bit_for_bit():
    cfg = SimConfig(initial_state=(0.0, 0.0, 0.05, 0.02, 0.0))  # paper disturbance on
    a = SimCore(cfg)
    b = SimCore(cfg, integrators=(a._f_meas, a._f_ctrl))
    for k in range(3):
        a.apply(0, [0.5 * k, -0.1, 0.2])
        b.apply(0, [0.5 * k, -0.1, 0.2])
        _, states = a.advance_control_period()
        for j in range(a.measurements_per_control):
            b.advance()
            assert states[j, 0].tobytes() == b.x[0].tobytes()


def test_paper_disturbance_changes_the_trajectory(core_none):
    cfg = SimConfig(initial_state=core_none.config.initial_state)
    with_d = SimCore(cfg)
    without = SimCore(core_none.config, integrators=(core_none._f_meas, core_none._f_ctrl))
    with_d.advance_control_period()
    without.advance_control_period()
    assert np.abs(with_d.x - without.x).max() > 1e-6
    assert np.abs(paper_disturbance(0.0125)).max() > 0


def test_grid_predicates(core_none):
    assert core_none.is_control_instant(40_000_000) and not core_none.is_control_instant(2_000_000)
    assert core_none.is_ground_truth_instant(10_000_000)
    assert not core_none.is_ground_truth_instant(12_000_000)
