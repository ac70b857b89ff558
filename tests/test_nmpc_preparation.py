"""The real-time iteration's preparation / feedback split (nmpc/preparation.py, Nmpc.prepare).

Independent truths: a prepared QP fed the very state it was prepared at is the whole step's
QP, so the torques must agree to rounding; the QP's data must not depend on the initial state
except through the bounds the feedback phase overwrites; and a closed loop run on prepared QPs
keeps the paper scenario's clearance and final error.
"""

from __future__ import annotations

import numpy as np
import pytest

from ballbot_control.nmpc import cbf
from ballbot_control.nmpc.controller import Nmpc, NmpcConfig, StateEstimate
from ballbot_control.nmpc.preparation import (Preparation, Tolerances, judge, posed_delay,
                                               reusable_reference)
from ballbot_control.reference.trajectory import from_waypoints
from ballbot_msgs_py.obstacle_markers import ObstacleEstimate
from ballbot_sim.dynamics import BallbotModel, N_X
from tests import nmpc_closed_loop as cl

MODEL = BallbotModel()
PERIOD_NS = cl.CONTROL_NS
PATH = from_waypoints([[0.0, 0.0], [2.0, 0.5]], 0.4)
OBSTACLES = [ObstacleEstimate(7, np.array([1.0, 0.45]), np.array([0.0, -0.1]), 0.2, 0)]


def _prep(t_ns=1_000, ids=frozenset({1, 2})):
    return Preparation(t_ns, np.zeros((3, 10)), ids, None, 0, 1e-3, np.zeros(10), np.zeros(5))


def test_judge_names_each_reason_and_accepts_matching_inputs():
    prep = _prep()
    tol = Tolerances(time_ns=0, reference=0.01, state=0.15, disturbance=1.0)
    x_ref, x0, d = np.zeros((3, 10)), np.zeros(10), np.zeros(5)
    ids = frozenset({1, 2})
    assert judge(None, 1_000, x_ref, ids, x0, d, tol) == "none"
    assert judge(prep, 1_000, x_ref, ids, x0, d, tol) == ""
    assert judge(prep, 1_001, x_ref, ids, x0, d, tol) == "time"
    assert judge(prep, 1_400, x_ref, ids, x0, d, Tolerances(500, 0.01, 0.15, 1.0)) == "time"
    assert judge(prep, 1_000, x_ref, frozenset({1}), x0, d, tol) == "obstacles"
    moved = x_ref.copy()
    moved[2, 0] = 0.011
    assert judge(prep, 1_000, moved, ids, x0, d, tol) == "reference"
    moved[2, 0] = 0.009
    assert judge(prep, 1_000, moved, ids, x0, d, tol) == ""
    moved[2, 0] = np.nan                       # a NaN reference is never "unchanged"
    assert judge(prep, 1_000, moved, ids, x0, d, tol) == "reference"
    assert judge(prep, 1_000, x_ref, ids, np.r_[np.zeros(7), 0.16, 0, 0], d, tol) == "state"
    assert judge(prep, 1_000, x_ref, ids, np.r_[np.zeros(7), 0.14, 0, 0], d, tol) == ""
    assert judge(prep, 1_000, x_ref, ids, x0, np.r_[0, 0, 1.2, 0, 0], tol) == "disturbance"


def test_posed_delay_moves_only_a_real_time_step_to_a_nearby_prepared_instant():
    tol = Tolerances(time_ns=5_000_000, reference=0.01, state=0.15, disturbance=1.0)
    prep = _prep(t_ns=20_006_000_000)
    stamp = 20_000_000_000
    assert posed_delay(prep, stamp, 0.0072, tol) == pytest.approx(0.006, abs=1e-12)
    assert posed_delay(prep, stamp, 0.0, tol) == 0.0             # lockstep: at the stamp
    assert posed_delay(prep, stamp, 0.0115, tol) == 0.0115       # 5.5 ms away: its own
    assert posed_delay(None, stamp, 0.0072, tol) == 0.0072
    assert posed_delay(_prep(t_ns=stamp - 1), stamp, 0.0072, tol) == 0.0072   # behind


def _warm(config=None) -> Nmpc:
    ctrl = Nmpc(config or NmpcConfig(), MODEL)
    ctrl.warm_up(keep=True)
    x = np.zeros(N_X)
    for k in range(5):                         # a few steps along the path, a plan in store
        res = ctrl.step(StateEstimate(k * PERIOD_NS, x), PATH, OBSTACLES)
        x = np.asarray(cl.plant(MODEL, "none")(x, res.u, k * 0.02)).ravel()
    return ctrl, x


def test_qp_data_depend_on_the_initial_state_only_through_its_bounds():
    ctrl, _ = _warm()
    solver, pr = ctrl.solver, ctrl.problem
    rng = np.random.default_rng(3)
    w = ctrl._w + 1e-3 * rng.standard_normal(pr.nw)
    slots = ctrl._relevant(w[pr.ix[0]], cbf.obstacle_arrays(OBSTACLES, 0)).slots
    p = pr.pack(w[pr.ix[0]], np.zeros(5), PATH.sample(pr.node_times), slots)
    p2 = p.copy()
    p2[0:N_X] += rng.standard_normal(N_X)
    out1 = [np.asarray(v).ravel() for v in solver.qp_function(w, p)]
    out2 = [np.asarray(v).ravel() for v in solver.qp_function(w, p2)]
    fixed = solver.layout.fixed_x0
    for name, a, b in zip(("a", "g", "lba", "uba", "lbx", "ubx"), out1, out2):
        if name in ("lbx", "ubx"):
            np.testing.assert_array_equal(a[N_X:], b[N_X:])
            assert not np.allclose(a[fixed], b[fixed])
        else:
            np.testing.assert_array_equal(a, b, err_msg=name)


def test_feedback_at_the_prepared_state_is_the_whole_step():
    ctrl, x = _warm()
    twin, _ = _warm()
    t_ns = 5 * PERIOD_NS
    assert ctrl.prepare(t_ns, PATH, OBSTACLES)
    prep = ctrl._preparation
    x_pred = ctrl._shifted(t_ns)[ctrl.problem.ix[0]]
    # the disturbance filter of both is at zero (no d_hat), so the two problems are the same
    fed = ctrl.step(StateEstimate(t_ns, x_pred), PATH, OBSTACLES)
    whole = twin.step(StateEstimate(t_ns, x_pred), PATH, OBSTACLES)
    assert fed.prepared and not whole.prepared and prep.prepare_time > 0.0
    np.testing.assert_allclose(fed.u, whole.u, rtol=0, atol=1e-10)
    np.testing.assert_allclose(fed.states, whole.states, rtol=0, atol=1e-10)
    assert ctrl.preparation_counts["used"] == 1


def test_feedback_answers_a_state_off_the_prediction_as_the_whole_step_does():
    # The feedback phase linearizes stage 0 at the predicted state, the whole step at the real
    # one. The torques then differ by the cross term of the state error and the QP's step
    # (first order in each, and small), against the torque change the error itself causes.
    ctrl, _ = _warm()
    twin, _ = _warm()
    at_prediction, _ = _warm()
    t_ns = 5 * PERIOD_NS
    ctrl.prepare(t_ns, PATH, OBSTACLES)
    x_pred = ctrl._shifted(t_ns)[ctrl.problem.ix[0]].copy()
    x_real = x_pred.copy()
    # ball and tilt rates off the prediction (0.1: the torque-rate term damps the response to a
    # state error, and 0.05 moved the torques by 0.07 N m only)
    x_real[[5, 7]] += 0.1
    fed = ctrl.step(StateEstimate(t_ns, x_real), PATH, OBSTACLES)
    whole = twin.step(StateEstimate(t_ns, x_real), PATH, OBSTACLES)
    unmoved = at_prediction.step(StateEstimate(t_ns, x_pred), PATH, OBSTACLES)
    assert fed.prepared and not whole.prepared
    response = np.max(np.abs(whole.u - unmoved.u))
    assert response > 0.1                      # the state error matters [N m]
    assert np.max(np.abs(fed.u - whole.u)) < 0.05 * response


def test_changed_inputs_solve_the_step_whole():
    ctrl, x = _warm()
    t_ns = 5 * PERIOD_NS
    new_path = from_waypoints([[0.0, 0.0], [0.0, 2.0]], 0.4)
    assert ctrl.prepare(t_ns, PATH, OBSTACLES)
    assert not ctrl.step(StateEstimate(t_ns, x), new_path, OBSTACLES).prepared
    assert ctrl.preparation_counts["reference"] == 1
    ctrl.prepare(t_ns + PERIOD_NS, PATH, OBSTACLES)
    newcomer = OBSTACLES + [ObstacleEstimate(8, np.array([0.5, -0.6]), np.zeros(2), 0.1, 0)]
    assert not ctrl.step(StateEstimate(t_ns + PERIOD_NS, x), PATH, newcomer).prepared
    assert ctrl.preparation_counts["obstacles"] == 1
    ctrl.prepare(t_ns + 2 * PERIOD_NS, PATH, OBSTACLES)
    assert not ctrl.step(StateEstimate(t_ns + 3 * PERIOD_NS, x), PATH, OBSTACLES).prepared
    assert ctrl.preparation_counts["time"] == 1
    ctrl.prepare(t_ns + 4 * PERIOD_NS, PATH, OBSTACLES)
    kicked = ctrl._preparation.x_predicted + np.r_[np.zeros(5), 0.3, 0, 0, 0, 0]
    assert not ctrl.step(StateEstimate(t_ns + 4 * PERIOD_NS, kicked), PATH, OBSTACLES).prepared
    assert ctrl.preparation_counts["state"] == 1


def test_the_prepared_samples_serve_only_the_same_reference_object_at_the_same_instant():
    samples = np.arange(30.0).reshape(3, 10)
    path = from_waypoints([[0.0, 0.0], [1.0, 0.0]], 0.5)
    prep = Preparation(1_000, samples, frozenset(), None, 0, 1e-3, np.zeros(10), np.zeros(5),
                       path)
    assert reusable_reference(prep, 1_000, path) is samples
    assert reusable_reference(prep, 1_001, path) is None
    assert reusable_reference(prep, 1_000, from_waypoints([[0.0, 0.0], [1.0, 0.0]], 0.5)) is None
    assert reusable_reference(None, 1_000, path) is None
    assert reusable_reference(_prep(), 1_000, path) is None       # prepared without a reference


class _CountingPath:
    """A reference that counts its samplings."""

    def __init__(self, path):
        self.path, self.calls = path, 0

    def sample(self, times):
        self.calls += 1
        return self.path.sample(times)


def test_a_step_on_the_prepared_reference_does_not_sample_it_again():
    ctrl, x = _warm()
    t_ns = 5 * PERIOD_NS
    counting = _CountingPath(PATH)
    assert ctrl.prepare(t_ns, counting, OBSTACLES)
    after_prepare = counting.calls
    x_pred = ctrl._preparation.x_predicted
    assert ctrl.step(StateEstimate(t_ns, x_pred), counting, OBSTACLES).prepared
    assert counting.calls == after_prepare
    # an equal reference in another object is sampled, and judged equal
    ctrl.prepare(t_ns + PERIOD_NS, PATH, OBSTACLES)
    other = _CountingPath(PATH)
    assert ctrl.step(StateEstimate(t_ns + PERIOD_NS, ctrl._preparation.x_predicted), other,
                     OBSTACLES).prepared
    assert other.calls >= 1


def test_a_real_time_step_is_posed_at_the_prepared_instant():
    ctrl, x = _warm()
    stamp = 5 * PERIOD_NS
    ctrl.prepare(stamp + 6_000_000, PATH, OBSTACLES)         # 6 ms of expected delay
    res = ctrl.step(StateEstimate(stamp, x), PATH, OBSTACLES, delay=0.0072)
    assert res.prepared and res.success
    assert ctrl._w_t_ns == stamp + 6_000_000                 # not stamp + 7.2 ms


def test_preparation_off_never_prepares():
    ctrl, x = _warm(NmpcConfig(preparation=False))
    assert not ctrl.prepare(5 * PERIOD_NS, PATH, OBSTACLES)
    assert not ctrl.step(StateEstimate(5 * PERIOD_NS, x), PATH, OBSTACLES).prepared


@pytest.mark.parametrize("name", ["paper_static", "paper_moving"])
def test_paper_scenario_on_prepared_qps_keeps_clearance_and_goal(name):
    x0, ref, obstacles, duration = cl.scenario(name)
    ctrl = Nmpc(NmpcConfig(), MODEL)
    ctrl.warm_up(keep=True)
    plant = cl.plant(MODEL, "paper")
    x = np.asarray(x0, dtype=float)
    clearance = np.inf
    steps = int(round(duration / 0.02))
    for k in range(steps):
        t_ns = k * PERIOD_NS
        t = t_ns * 1e-9
        seen = [ObstacleEstimate(i, np.asarray(o[0]) + np.asarray(o[1]) * t, np.asarray(o[1]),
                                 o[2], t_ns) for i, o in enumerate(obstacles)]
        res = ctrl.step(StateEstimate(t_ns, x), ref, seen)
        ctrl.prepare(t_ns + PERIOD_NS, ref, seen)
        centres = np.array([s.position for s in seen])
        radii = np.array([s.radius for s in seen])
        clearance = min(clearance, float(np.min(np.hypot(*(centres - x[0:2]).T) - radii)))
        x = np.asarray(plant(x, res.u, t)).ravel()
    assert ctrl.preparation_counts["used"] >= 0.95 * steps
    assert res.fallback_count == 0
    assert clearance > 0.0
    assert np.hypot(x[0] - 3.0, x[1] - 3.0) <= 0.1
