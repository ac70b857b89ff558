"""hpipm called directly (ballbot_control.nmpc.hpipm_direct) against CasADi's hpipm plugin.

The truth is CasADi's plugin on the very same QP arrays: the direct call must give its step and
multipliers, and a controller on it must give the plugin controller's torques, over closed loops
whose CBF rows and bounds become active. The library is the one ``make venv`` installs
(``python -m ballbot_control.install_hpipm``); where the CPU cannot run it, the tests check that
the controller says so and falls back.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import casadi
import numpy as np
import pytest

from ballbot_control import install_hpipm
from ballbot_control.nmpc import hpipm_direct
from ballbot_control.nmpc.config import NmpcConfig
from ballbot_control.nmpc.controller import Nmpc, StateEstimate
from ballbot_msgs_py.config import ConfigError
from ballbot_msgs_py.obstacle_markers import ObstacleEstimate
from ballbot_sim.dynamics import BallbotModel
from tests import nmpc_closed_loop as cl

CAN_RUN = hpipm_direct.cpu_supports_library()


@pytest.fixture(scope="module")
def model():
    return BallbotModel()


def _seen(obstacles, t_ns):
    t = t_ns * 1e-9
    return [ObstacleEstimate(i, np.asarray(o[0]) + np.asarray(o[1]) * t, np.asarray(o[1]), o[2],
                             t_ns) for i, o in enumerate(obstacles)]


def _plugin_answer(buffered):
    """CasADi's plugin on the arrays the direct call just solved (a plain call)."""
    qp = buffered.backend.qp
    args = {k: buffered.args[k] for k in ("g", "lba", "uba", "lbx", "ubx", "x0")}
    args["h"] = casadi.DM(qp.sparsity_in("h"), buffered.args["h"])
    args["a"] = casadi.DM(qp.sparsity_in("a"), buffered.args["a"])
    sol = qp(**args)
    return ({k: np.asarray(sol[k]).ravel() for k in ("x", "lam_a", "lam_x")},
            qp.stats())


def test_the_library_make_venv_installs_loads_here():
    if not CAN_RUN:
        assert "lacks" in hpipm_direct.unavailable_reason()
        assert hpipm_direct.load() is None
        return
    assert hpipm_direct.unavailable_reason() is None
    assert hpipm_direct.load() is not None
    assert Nmpc(NmpcConfig(), BallbotModel()).solver.backend.binding == "direct"


@pytest.mark.skipif(not CAN_RUN, reason="this CPU lacks AVX2/FMA; checked by the test above")
@pytest.mark.parametrize("scenario,step", [("paper_static", 0.1), ("paper_moving", 0.05)])
def test_each_qp_of_a_closed_loop_is_solved_as_casadis_plugin_solves_it(model, scenario, step):
    """Every 10th QP of the first 5 s (static) / 4 s (moving) of the closed loop, which pass the
    obstacles: the direct call's step, multipliers, iteration count and status against the
    plugin's on the same arrays."""
    ctrl = Nmpc(NmpcConfig(step=step, hpipm_binding="direct"), model)
    x0, ref, obstacles, _ = cl.scenario(scenario)
    plant = cl.plant(model, "paper")
    buffered = ctrl.solver.buffered
    x = np.asarray(x0, dtype=float)
    compared, cbf_active, bound_active = 0, 0.0, 0.0
    steps = 250 if scenario == "paper_static" else 200
    for k in range(steps):
        t_ns = k * cl.CONTROL_NS
        out = ctrl.step(StateEstimate(t_ns, x), ref, _seen(obstacles, t_ns))
        if k % 10 == 9:
            mine = [np.zeros(buffered.results[n].size) for n in ("x", "lam_a", "lam_x")]
            stats = buffered.direct.solve(buffered.flat, *mine)
            theirs, their_stats = _plugin_answer(buffered)
            assert stats["success"] and their_stats["success"]
            assert stats["iter_count"] == their_stats["iter_count"]
            np.testing.assert_allclose(mine[0], theirs["x"], rtol=0, atol=1e-8)
            for got, want in ((mine[1], theirs["lam_a"]), (mine[2][10:], theirs["lam_x"][10:])):
                scale = max(1.0, float(np.max(np.abs(want))))
                np.testing.assert_allclose(got, want, rtol=0, atol=1e-7 * scale)
            # not compared: the multipliers of x_0, fixed by lbx = ubx. CasADi's newer hpipm
            # computes them as an equality's; this one as two opposing bounds' difference, and
            # the two part by up to 40 % (the step itself agrees to 1e-9). Nothing reads them:
            # hpipm starts cold (the RTI's warm start of the multipliers goes unused)
            cbf_active = max(cbf_active, float(np.max(np.abs(
                theirs["lam_a"][ctrl.solver.layout.cbf_rows_qp]), initial=0.0)))
            bound_active = max(bound_active, float(np.max(np.abs(theirs["lam_x"][10:]))))
            compared += 1
        ctrl.prepare(t_ns + cl.CONTROL_NS, ref, _seen(obstacles, t_ns + cl.CONTROL_NS))
        x = np.asarray(plant(x, out.u, k * cl.CONTROL_NS * 1e-9)).ravel()
    assert compared == steps // 10
    assert bound_active > 1e-3          # the comparison covered active bounds ...
    assert cbf_active > 0.1             # ... and active CBF rows


@pytest.mark.skipif(not CAN_RUN, reason="this CPU lacks AVX2/FMA; checked by the first test")
def test_a_controller_on_the_direct_call_gives_the_plugin_controllers_torques(model):
    """Two controllers, one per binding, both prepared, stepped on the same states of the
    paper_moving loop for 4 s (its first obstacle passes from 1 s on)."""
    ctrls = {b: Nmpc(NmpcConfig(hpipm_binding=b), model) for b in ("direct", "casadi")}
    assert {b: c.solver.backend.binding for b, c in ctrls.items()} == {
        "direct": "direct", "casadi": "casadi"}
    x0, ref, obstacles, _ = cl.scenario("paper_moving")
    plant = cl.plant(model, "paper")
    x = np.asarray(x0, dtype=float)
    worst = 0.0
    for k in range(200):
        t_ns = k * cl.CONTROL_NS
        outs = {b: c.step(StateEstimate(t_ns, x), ref, _seen(obstacles, t_ns))
                for b, c in ctrls.items()}
        worst = max(worst, float(np.max(np.abs(outs["direct"].u - outs["casadi"].u))))
        for c in ctrls.values():
            c.prepare(t_ns + cl.CONTROL_NS, ref, _seen(obstacles, t_ns + cl.CONTROL_NS))
        x = np.asarray(plant(x, outs["casadi"].u, t_ns * 1e-9)).ravel()
    assert worst < 1e-6                 # N m, of a 5 N m limit: the IPM's own tolerance
    assert ctrls["direct"].preparation_counts["used"] >= 190
    assert outs["direct"].fallback_count == 0


def test_without_the_library_auto_uses_the_plugin_and_direct_says_why(model, tmp_path,
                                                                      monkeypatch):
    monkeypatch.setenv(hpipm_direct.LIBRARY_DIR_ENV, str(tmp_path))
    assert "libblasfeo.so is missing" in hpipm_direct.unavailable_reason()
    assert hpipm_direct.load() is None
    assert Nmpc(NmpcConfig(hpipm_binding="auto"), model).solver.backend.binding == "casadi"
    with pytest.raises(ValueError, match="hpipm_binding 'direct': .*missing"):
        Nmpc(NmpcConfig(hpipm_binding="direct"), model)


def test_a_library_that_does_not_load_falls_back_with_the_loaders_reason(model, tmp_path,
                                                                         monkeypatch):
    for name in ("libblasfeo.so", "libhpipm.so"):
        (tmp_path / name).write_bytes(b"not an ELF file")
    monkeypatch.setenv(hpipm_direct.LIBRARY_DIR_ENV, str(tmp_path))
    if not CAN_RUN:
        assert "lacks" in hpipm_direct.unavailable_reason()
        return
    assert hpipm_direct.load() is None
    assert "does not load" in hpipm_direct.unavailable_reason()
    assert Nmpc(NmpcConfig(), model).solver.backend.binding == "casadi"
    with pytest.raises(ValueError, match="does not load"):
        Nmpc(NmpcConfig(hpipm_binding="direct"), model)


def test_the_library_is_looked_for_in_the_prefix_then_the_users_data_dir(tmp_path, monkeypatch):
    monkeypatch.delenv(hpipm_direct.LIBRARY_DIR_ENV, raising=False)
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path))
    prefix_dir, user_dir = hpipm_direct.candidate_dirs()
    assert prefix_dir == Path(sys.prefix) / "opt" / "hpipm"
    assert user_dir == tmp_path / "ballbot" / "hpipm"
    monkeypatch.setenv(hpipm_direct.LIBRARY_DIR_ENV, str(tmp_path / "elsewhere"))
    assert hpipm_direct.library_dir() == tmp_path / "elsewhere"


def test_the_cpu_check_reads_the_flags_line():
    assert hpipm_direct.cpu_supports_library("processor : 0\nflags : sse avx avx2 fma bmi2\n")
    assert not hpipm_direct.cpu_supports_library("flags : sse avx fma\n")
    assert not hpipm_direct.cpu_supports_library("processor : 0\n")


def test_an_unknown_binding_is_refused():
    with pytest.raises(ConfigError, match="hpipm_binding: must be one of"):
        NmpcConfig(hpipm_binding="fast")


def test_the_installer_refuses_a_wheel_that_is_not_the_pinned_one(tmp_path):
    fake = tmp_path / install_hpipm.WHEEL_NAME
    fake.write_bytes(b"not a wheel")
    with pytest.raises(install_hpipm.InstallError, match="is not the pinned"):
        install_hpipm.extract(fake, tmp_path / "lib")
    assert not (tmp_path / "lib" / "libhpipm.so").exists()
    done = subprocess.run([sys.executable, "-m", "ballbot_control.install_hpipm", "--wheel",
                           str(fake), "--dir", str(tmp_path / "lib")],
                          capture_output=True, text=True)
    assert done.returncode == 1
    assert done.stderr.count("\n") == 1 and "install_hpipm: error:" in done.stderr
    assert "Traceback" not in done.stderr
