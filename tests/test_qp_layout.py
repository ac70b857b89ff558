"""The RTI's QP layout and QP backend are independent parts: any plugin solves any layout.

The truth is the problem itself: the dense and the stage-wise layouts pose the same QP, so the
same plugin (piqp) must give the same controller steps on both, with an obstacle and the tilt
bound active. hpipm needs the stage structure and refuses the dense layout.
"""

from __future__ import annotations

import numpy as np
import pytest

from ballbot_control.nmpc.controller import Nmpc, NmpcConfig, StateEstimate
from ballbot_control.nmpc.qp_backend import QpBackend
from ballbot_control.nmpc.rti import DenseLayout, RtiSolver
from ballbot_control.nmpc.rti_staged import StageWiseLayout
from ballbot_control.reference.trajectory import from_waypoints
from ballbot_msgs_py.obstacle_markers import ObstacleEstimate
from ballbot_sim.dynamics import BallbotModel

MODEL = BallbotModel()
CONTROL_NS = 20_000_000


def steps_with(layout_cls, plugin: str, count: int = 3) -> np.ndarray:
    ctrl = Nmpc(NmpcConfig(qp_solver="piqp"), MODEL)
    cfg = ctrl.config.replace(qp_solver=plugin)
    ctrl.solver = RtiSolver(ctrl.problem, cfg, layout_cls(ctrl.problem))
    x = np.r_[0.1, 0, 0, np.radians(3), 0, 0.2, 0, 0, 0, 0]
    ref = from_waypoints([[0.0, 0.0], [3.0, 3.0]], 0.3536)
    obstacle = [ObstacleEstimate(0, np.array([0.45, 0.3]), np.zeros(2), 0.2, 0)]
    out = []
    for k in range(count):
        res = ctrl.step(StateEstimate(k * CONTROL_NS, x), ref, obstacle)
        assert res.success and res.fallback == "none", res.status
        out.append(res.u)
    return np.array(out)


def test_one_plugin_gives_the_same_steps_on_both_layouts():
    dense = steps_with(DenseLayout, "piqp")
    staged = steps_with(StageWiseLayout, "piqp")
    assert np.max(np.abs(dense)) > 0.05  # the steps do something
    np.testing.assert_allclose(staged, dense, atol=1e-6)


def test_layouts_describe_the_same_problem():
    ctrl = Nmpc(NmpcConfig(qp_solver="piqp"), MODEL)
    dense, staged = DenseLayout(ctrl.problem), StageWiseLayout(ctrl.problem)
    assert dense.structure is None and staged.structure["N"] == ctrl.problem.n
    assert dense.n_w == staged.n_w == ctrl.problem.nw
    # the stage-wise layout fixes x_0 by bounds instead of 10 rows
    assert staged.n_g == dense.n_g - 10
    # a permutation of the same Hessian
    order = np.argsort(staged.to_problem_order(np.arange(staged.n_w)))
    h_dense = np.asarray(dense.hessian.full())
    np.testing.assert_array_equal(np.asarray(staged.hessian.full()), h_dense[np.ix_(order, order)])


def test_hpipm_needs_the_stage_structure():
    ctrl = Nmpc(NmpcConfig(qp_solver="piqp"), MODEL)
    with pytest.raises(ValueError, match="stage-wise"):
        QpBackend("hpipm", DenseLayout(ctrl.problem))
    backend = QpBackend("hpipm", StageWiseLayout(ctrl.problem))
    assert backend.backup_qp is not None and backend.backup_solves == 0
    assert QpBackend("piqp", DenseLayout(ctrl.problem)).backup_qp is None


@pytest.mark.parametrize("layout_cls, plugin", [(StageWiseLayout, "hpipm"), (DenseLayout, "piqp")])
def test_one_compiled_call_and_buffers_give_the_reference_steps(layout_cls, plugin):
    """The default QP path (one compiled function writing the QP's arrays into the plugin's
    buffers) against the plain one (stage function, numpy QP data, plain plugin call): the
    same QPs, so the same torques to rounding, over steps that warm-start each other."""
    cfg = NmpcConfig(qp_solver=plugin)
    ctrl = Nmpc(cfg, MODEL)
    solvers = {fused: RtiSolver(ctrl.problem, cfg, layout_cls(ctrl.problem), fused=fused)
               for fused in (True, False)}
    x = np.r_[0.1, 0, 0, np.radians(3), 0, 0.2, 0, 0, 0, 0]
    ref = from_waypoints([[0.0, 0.0], [3.0, 3.0]], 0.3536)
    obstacle = [ObstacleEstimate(0, np.array([0.45, 0.3]), np.zeros(2), 0.2, 0)]
    torques = {}
    for fused, solver in solvers.items():
        ctrl.reset()
        ctrl.u_last = np.zeros(3)       # the torque-rate term's last command: the same start
        ctrl.solver = solver
        out = []
        for k in range(4):
            res = ctrl.step(StateEstimate(k * CONTROL_NS, x), ref, obstacle)
            assert res.success and res.fallback == "none", res.status
            out.append(res.inputs)
        torques[fused] = np.array(out)
    assert solvers[True].fused and not solvers[False].fused
    assert np.max(np.abs(torques[False][:, 0])) > 0.05  # the steps do something
    np.testing.assert_allclose(torques[True], torques[False], rtol=0, atol=1e-9)
