"""The orchestrator: process supervision, CLI errors, and a node killed in a real run."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from ballbot_msgs_py.orchestrator.supervisor import Supervisor, abort_stacks, describe_exit, wait_any
from tests.ros_harness import REPO, pids_of

ORCH = [sys.executable, str(REPO / "orchestrate.py")]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie is dead for our purposes
        return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


def _script(tmp_path: Path, name: str, body: str) -> list[str]:
    path = tmp_path / f"{name}.py"
    path.write_text(textwrap.dedent(body))
    return [sys.executable, str(path)]


# --- supervision with stand-in children (tests of the supervisor itself) -------------------------

def test_stop_all_escalates_and_kills_grandchildren(tmp_path):
    sup = Supervisor(tmp_path / "logs")
    stubborn = sup.start("stubborn", _script(tmp_path, "stubborn", """
        import signal, time
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        print("ready", flush=True)
        time.sleep(60)
    """))
    parent = sup.start("parent", _script(tmp_path, "parent", f"""
        import subprocess, sys, time
        child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
        open({str(tmp_path / 'grandchild.pid')!r}, "w").write(str(child.pid))
        time.sleep(60)
    """))
    polite = sup.start("polite", [sys.executable, "-c", "import time; time.sleep(60)"])
    deadline = time.monotonic() + 10
    while not (tmp_path / "grandchild.pid").exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    grandchild = int((tmp_path / "grandchild.pid").read_text())
    while "ready" not in (stubborn.log_tail() or "") and time.monotonic() < deadline:
        time.sleep(0.05)
    t0 = time.monotonic()
    sup.stop_all(timeout=1.0)
    elapsed = time.monotonic() - t0
    assert polite.poll() == -signal.SIGINT or polite.poll() == 130 or polite.poll() == 1
    assert stubborn.poll() == -signal.SIGABRT          # ignored SIGINT and SIGTERM
    assert sup.aborted == [stubborn]
    # faulthandler wrote where it was: the main thread in time.sleep of the script's last line
    stacks = abort_stacks(stubborn)
    assert stacks.startswith("Fatal Python error: Aborted"), stubborn.log_tail(20)
    assert "stubborn.py\", line 6 in <module>" in stacks, stacks
    assert not list(tmp_path.rglob("core*"))           # and no core file
    assert elapsed < 6.0
    time.sleep(0.2)
    for pid in (stubborn.pid, parent.pid, polite.pid, grandchild):
        assert not _alive(pid), f"pid {pid} survived"


def test_abort_leaves_a_silent_child_s_stack_in_its_log(tmp_path):
    """What a start-up timeout does to a node that never logged a line: SIGABRT, and the
    stack of where it waits (here a blocking C call, which holds up no signal handler)."""
    sup = Supervisor(tmp_path / "logs")
    silent = sup.start("silent", _script(tmp_path, "silent", """
        import select
        select.select([], [], [], 60)
    """))
    time.sleep(1.0)
    assert silent.log_tail(1) == ""
    sup.abort([silent])
    assert silent.poll() == -signal.SIGABRT and sup.aborted == [silent]
    stacks = abort_stacks(silent)
    assert "silent.py\", line 3 in <module>" in stacks, silent.log_tail(20)
    sup.stop_all()


def test_wait_any_reports_the_dead_child_and_its_exit_code(tmp_path):
    sup = Supervisor(tmp_path / "logs")
    sleeper = sup.start("sleeper", [sys.executable, "-c", "import time; time.sleep(60)"])
    crasher = sup.start("crasher", [sys.executable, "-c",
                                    "import sys; print('boom: bad thing'); sys.exit(3)"])
    dead = wait_any(sup.children, timeout=20)
    assert dead is crasher and dead.poll() == 3
    assert describe_exit(dead.poll()) == "exit code 3"
    assert "boom: bad thing" in dead.log_tail()
    os.kill(sleeper.pid, signal.SIGKILL)
    assert wait_any([sleeper], timeout=10) is sleeper
    assert describe_exit(sleeper.poll()) == "killed by SIGKILL (exit code -9)"
    sup.stop_all()


# --- CLI ------------------------------------------------------------------------------------------

@pytest.mark.parametrize("command", ["run", "report", "demo", "record", "play", "info"])
def test_every_subcommand_has_help(command):
    res = subprocess.run(ORCH + [command, "--help"], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    assert "usage:" in res.stdout.lower()


@pytest.mark.parametrize("content, expected", [
    (None, "no such file"),
    ("name: x\nduration: [1\n", "not valid YAML"),
    ("name: x\nduration: 5\ninitial_state: [0, 0, 0, 0, 0]\n", "reference"),
    ("name: x\nduration: 5\ninitial_state: [0, 0, 0, 0, 0]\nreference: external\n"
     "obstacles:\n  - {position: [1, 1], velocity: [0, 0], radius: -0.3}\n", "radius"),
    ("name: x\nduration: 5\nbogus: 1\ninitial_state: [0, 0, 0, 0, 0]\nreference: external\n",
     "bogus"),
])
def test_bad_scenario_is_one_line_and_nonzero(tmp_path, content, expected):
    path = tmp_path / "scenario.yaml"
    if content is not None:
        path.write_text(content)
    res = subprocess.run(ORCH + ["run", str(path)], capture_output=True, text=True, timeout=60)
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and expected in lines[0], res.stderr
    assert "Traceback" not in res.stderr + res.stdout


def test_bad_params_file_and_options_are_refused(tmp_path):
    params = tmp_path / "params.yaml"
    params.write_text("nmcp_node:\n  ros__parameters:\n    use_cbf: false\n")
    scenario = str(REPO / "config" / "scenarios" / "paper_static.yaml")
    for extra, expected in ((["--params", str(params)], "nmcp_node: unknown node"),
                            (["--duration", "-1"], "--duration"),
                            (["--domain-id", "999"], "--domain-id"),
                            (["--realtime", "--realtime-priority", "100"],
                             "--realtime-priority")):
        res = subprocess.run(ORCH + ["run", scenario, *extra], capture_output=True, text=True,
                             timeout=60)
        assert res.returncode == 2 and expected in res.stderr, res.stderr
        assert len(res.stderr.strip().splitlines()) == 1


def test_report_of_a_non_bag_is_one_line(tmp_path):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(os.urandom(4096))
    for target in (tmp_path / "missing", tmp_path, junk):
        res = subprocess.run(ORCH + ["report", str(target), "--out", str(tmp_path / "r")],
                             capture_output=True, text=True, timeout=60)
        assert res.returncode == 2, res.stderr
        assert len(res.stderr.strip().splitlines()) == 1 and "Traceback" not in res.stderr


# --- a real run: kill one node mid-run -------------------------------------------------------------

def _wait_for(predicate, timeout):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.1)
    return predicate()


@pytest.mark.ros
@pytest.mark.parametrize("victim", ["ballbot_control.eso_node", "ballbot_control.nmpc_node",
                                    "ballbot_sim.sim_node"])
def test_killed_node_is_named_and_everything_stops(tmp_path, victim):
    from mcap.reader import make_reader
    from tests.ros_harness import assert_no_leftovers

    bag = tmp_path / "bag"
    scenario = str(REPO / "config" / "scenarios" / "paper_static.yaml")
    proc = subprocess.Popen(ORCH + ["run", scenario, "--bag", str(bag), "--out", str(tmp_path),
                                    "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        log = tmp_path / "logs" / "sim_node.log"
        assert _wait_for(lambda: log.exists() and "starting at t = 0" in log.read_text(), 120), \
            "the simulator never started"
        time.sleep(2.0)                                   # mid-run
        assert proc.poll() is None, proc.communicate()
        pids = pids_of(victim)
        assert len(pids) == 1
        os.kill(pids[0], signal.SIGKILL)
        t0 = time.monotonic()
        _, err = proc.communicate(timeout=30)
        elapsed = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    name = victim.rsplit(".", 1)[-1]
    assert proc.returncode == 1, err
    assert elapsed < 5.0, f"orchestrator took {elapsed:.1f} s to exit"
    assert f"node {name} died (killed by SIGKILL" in err
    time.sleep(0.3)
    assert_no_leftovers()
    files = sorted(bag.glob("*.mcap"))
    assert files, "no bag written"
    with open(files[0], "rb") as f:
        count = sum(1 for _ in make_reader(f).iter_messages())
    assert count > 0


@pytest.mark.ros
def test_realtime_run_puts_the_chain_under_sched_fifo_once_it_runs(tmp_path):
    """Read from the kernel while the run is under way: the sim, ESO, obstacle node and NMPC
    at 50, 49, 48 and 47 (or, where FIFO is not permitted, the normal policy and a warning),
    and summary.json says the same."""
    import json

    from tests.ros_harness import assert_no_leftovers
    from tests.test_scheduling import _may_use_fifo

    permitted = _may_use_fifo()
    scenario = str(REPO / "config" / "scenarios" / "paper_static.yaml")
    proc = subprocess.Popen(ORCH + ["run", scenario, "--realtime", "--duration", "3",
                                    "--out", str(tmp_path), "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    modules = {"sim_node": "ballbot_sim.sim_node", "eso_node": "ballbot_control.eso_node",
               "obstacles_node": "ballbot_obstacles.obstacles_node",
               "nmpc_node": "ballbot_control.nmpc_node"}
    try:
        log = tmp_path / "logs" / "sim_node.log"
        assert _wait_for(lambda: log.exists() and "starting at t = 0" in log.read_text(), 120), \
            "the simulator never started"
        time.sleep(1.0)
        seen = {}
        for name, module in modules.items():
            (pid,) = pids_of(module)
            seen[name] = (os.sched_getscheduler(pid), os.sched_getparam(pid).sched_priority)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 0, err
    summary = json.loads((tmp_path / "summary.json").read_text())
    if permitted:
        expected = {"sim_node": 50, "eso_node": 49, "obstacles_node": 48, "nmpc_node": 47}
        assert seen == {n: (os.SCHED_FIFO, p) for n, p in expected.items()}
        assert summary["scheduling"] == {n: f"SCHED_FIFO {p}" for n, p in expected.items()}
        assert "warning" not in err
    else:
        assert seen == {n: (os.SCHED_OTHER, 0) for n in modules}
        assert "warning: the control chain runs at the normal policy" in err
    assert summary["status"] == "completed" and summary["collision"] is False
    # the run's sim held t = 0 for the chain's first command (first_command_timeout)
    assert "every controller answered t = 0 within" in log.read_text()
    time.sleep(0.3)
    assert_no_leftovers()


@pytest.mark.ros
def test_sigterm_stops_the_run_and_finalizes_the_bag(tmp_path):
    import json

    from mcap.reader import make_reader
    from tests.ros_harness import assert_no_leftovers

    bag = tmp_path / "bag"
    scenario = str(REPO / "config" / "scenarios" / "paper_moving.yaml")
    proc = subprocess.Popen(ORCH + ["run", scenario, "--bag", str(bag), "--out", str(tmp_path),
                                    "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        log = tmp_path / "logs" / "sim_node.log"
        assert _wait_for(lambda: log.exists() and "starting at t = 0" in log.read_text(), 120)
        time.sleep(2.0)
        assert proc.poll() is None
        proc.send_signal(signal.SIGTERM)
        t0 = time.monotonic()
        _, err = proc.communicate(timeout=30)
        elapsed = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130, err
    assert elapsed < 5.0 and "interrupted" in err
    time.sleep(0.3)
    assert_no_leftovers()
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["status"] == "interrupted" and summary["sim_time_s"] < 15.0
    with open(sorted(bag.glob("*.mcap"))[0], "rb") as f:
        reader = make_reader(f)
        assert reader.get_summary() is not None          # finalized: summary section written
        topics = {c.topic for c in reader.get_summary().channels.values()}
    assert "/ballbot/ground_truth/state" in topics
