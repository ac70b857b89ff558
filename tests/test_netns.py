"""Across hosts: plant and controller in two network namespaces over a veth pair.

Namespace P holds the plant side (sim_node + eso_node), namespace C the controller side
(obstacles_node + the controller + the plan publisher / listener ``tests.netns_peer``). They are
joined by a veth pair with the addresses 192.0.2.1/30 and 192.0.2.2/30 (TEST-NET-1, never
routed; the namespaces have no other interface and no default route, so no packet can leave
them). DDS is forced onto UDP: ``FASTDDS_BUILTIN_TRANSPORTS=UDPv4`` (no shared memory, which
would otherwise cross namespaces through /dev/shm), ``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET`` and
each side's peer in ``ROS_STATIC_PEERS``. This is the code path of two machines. The veth byte
counters prove the traffic went over the link.

Needs root (``ip netns add``); CI runs as root. ``iproute2`` is installed by ``make netns-deps``.
If the sandbox forbids namespaces the test fails and says so with the exact error.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.ros_harness import CONFIG, REPO

pytestmark = [pytest.mark.faults, pytest.mark.ros]
ADDR = {"p": "192.0.2.1", "c": "192.0.2.2"}
ROS = ["--ros-args"]   # every node loads its installed defaults (config/*.yaml) itself
SCENARIO = CONFIG / "scenarios" / "paper_static.yaml"


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    ip = shutil.which("ip") or "/usr/sbin/ip"
    res = subprocess.run([ip, *args], capture_output=True, text=True, timeout=20)
    if check and res.returncode != 0:
        raise RuntimeError(f"`ip {' '.join(args)}` failed ({res.returncode}): "
                           f"{res.stderr.strip() or res.stdout.strip()}")
    return res


class NetnsPair:
    """Two namespaces joined by a veth pair; processes started inside them; all torn down."""

    def __init__(self, tag: str, log_dir: Path):
        self.ns = {"p": f"bbp{tag}", "c": f"bbc{tag}"}
        self.dev = {"p": f"bbvp{tag}", "c": f"bbvc{tag}"}
        self.log_dir = log_dir
        self.procs: list[tuple[str, subprocess.Popen]] = []

    def up(self) -> None:
        if shutil.which("ip") is None and not Path("/usr/sbin/ip").exists():
            raise RuntimeError("the `ip` command (iproute2) is missing: run `make netns-deps`")
        self.down()                                    # leftovers of an interrupted run
        for side in "pc":
            _ip("netns", "add", self.ns[side])
        _ip("link", "add", self.dev["p"], "type", "veth", "peer", "name", self.dev["c"])
        for side in "pc":
            ns, dev = self.ns[side], self.dev[side]
            _ip("link", "set", dev, "netns", ns)
            _ip("-n", ns, "addr", "add", f"{ADDR[side]}/30", "dev", dev)
            _ip("-n", ns, "link", "set", "lo", "up")
            _ip("-n", ns, "link", "set", dev, "up")
            # DDS discovery multicast (239.255.0.1) goes out of the veth and nowhere else
            _ip("-n", ns, "route", "add", "224.0.0.0/4", "dev", dev)

    def down(self) -> None:
        for name, popen in self.procs:
            if popen.poll() is None:
                for sig, wait in ((signal.SIGINT, 5.0), (signal.SIGKILL, 2.0)):
                    try:
                        os.killpg(popen.pid, sig)
                        popen.wait(wait)
                        break
                    except (ProcessLookupError, subprocess.TimeoutExpired):
                        continue
            try:
                os.killpg(popen.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
        self.procs.clear()
        for side in "pc":
            _ip("netns", "del", self.ns[side], check=False)   # deletes the veth pair too

    def env(self, side: str) -> dict[str, str]:
        other = "c" if side == "p" else "p"
        env = dict(os.environ)
        env.update({"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", "ROS_STATIC_PEERS": ADDR[other],
                    "FASTDDS_BUILTIN_TRANSPORTS": "UDPv4", "PYTHONUNBUFFERED": "1",
                    "PYTHONPATH": str(REPO) + os.pathsep + env.get("PYTHONPATH", "")})
        env.pop("ROS_LOCALHOST_ONLY", None)
        return env

    def start(self, side: str, name: str, module: str, args: list[str]) -> subprocess.Popen:
        log = open(self.log_dir / f"{name}.log", "wb")
        popen = subprocess.Popen(
            ["ip", "netns", "exec", self.ns[side], sys.executable, "-m", module, *args],
            cwd=REPO, env=self.env(side), stdout=log, stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL, start_new_session=True)
        log.close()
        self.procs.append((name, popen))
        return popen

    def rx_bytes(self, side: str) -> int:
        out = _ip("-n", self.ns[side], "-s", "-j", "link", "show", self.dev[side]).stdout
        return int(json.loads(out)[0]["stats64"]["rx"]["bytes"])

    def logs(self) -> str:
        return "\n".join(f"--- {name}\n{(self.log_dir / f'{name}.log').read_text(errors='replace')[-3000:]}"
                         for name, _ in self.procs)


@pytest.fixture
def netns(tmp_path):
    pair = NetnsPair(str(os.environ.get("ROS_DOMAIN_ID", os.getpid() % 200)), tmp_path)
    try:
        pair.up()
    except (RuntimeError, OSError) as exc:
        pair.down()
        pytest.fail(f"network namespaces are not available in this sandbox: {exc}")
    try:
        yield pair
    finally:
        pair.down()
        left = _ip("netns", "list").stdout
        assert pair.ns["p"] not in left and pair.ns["c"] not in left, left


def _run_across(pair: NetnsPair, tmp_path: Path, duration: float, controller: str,
                timeout: float) -> dict:
    """Plant side in P, controller side in C; return the listener's summary (+ veth counters)."""
    out = tmp_path / "summary.json"
    before = pair.rx_bytes("p"), pair.rx_bytes("c")
    peer_args = [str(SCENARIO), str(out), "--duration", str(duration), "--timeout", str(timeout)]
    if controller == "lqr":
        peer_args.append("--lqr")
    peer = pair.start("c", "netns_peer", "tests.netns_peer", peer_args)
    pair.start("c", "obstacles_node", "ballbot_obstacles.obstacles_node",
               ROS + ["-p", f"scenario_file:={SCENARIO}"])
    if controller == "nmpc":
        pair.start("c", "nmpc_node", "ballbot_control.nmpc_node", ROS)
        # the plant starts once the controller is built and has had time to discover the
        # peer's plan across the veth (as the orchestrator waits for the plan subscription):
        # a plant started during the controller's warm-up left it holding at the origin for
        # the first 4 s of sim time, then chasing the timed path (seen: 21.6 deg of tilt)
        log = pair.log_dir / "nmpc_node.log"
        deadline = time.monotonic() + 120.0
        while time.monotonic() < deadline and not (log.exists() and "NMPC " in log.read_text()):
            time.sleep(0.1)
        time.sleep(3.0)
    pair.start("p", "eso_node", "ballbot_control.eso_node", ROS)
    sim = pair.start("p", "sim_node", "ballbot_sim.sim_node",
                     ROS + ["-p", f"duration:={duration}", "-p", "start_timeout:=60.0"])
    try:
        peer.wait(timeout + 30)
        sim.wait(30)
    except subprocess.TimeoutExpired:
        pass
    assert sim.returncode == 0, pair.logs()
    assert peer.returncode == 0 and out.exists(), pair.logs()
    summary = json.loads(out.read_text())
    summary["veth_rx_bytes"] = {"plant": pair.rx_bytes("p") - before[0],
                                "controller": pair.rx_bytes("c") - before[1]}
    return summary


def test_lockstep_loop_runs_over_udp_between_namespaces(netns, tmp_path):
    """Plant + ESO in one namespace, an LQR on the estimate in the other: the lockstep loop
    closes over the veth (every control instant crosses it twice) and the plant stays upright."""
    duration = 3.0
    summary = _run_across(netns, tmp_path, duration, "lqr", timeout=150.0)
    assert summary["all_finite"] and summary["sim_time_s"] >= duration - 0.011, summary
    assert summary["truth_samples"] >= 100 * duration, summary   # ground truth at 100 Hz
    assert summary["max_tilt_deg"] < 20.0, summary
    # measurements, clock and ground truth (~100 kB/s of sim time) crossed to the controller;
    # the commands came back
    rx = summary["veth_rx_bytes"]
    assert rx["controller"] > 100_000 and rx["plant"] > 10_000, rx
    print(f"\nnetns lockstep over UDP: {summary['sim_time_s']:.2f} s sim in "
          f"{summary['wall_time_s']:.1f} s wall, veth rx {rx}, max tilt "
          f"{summary['max_tilt_deg']:.2f} deg")


@pytest.mark.slow
def test_paper_scenario_passes_across_namespaces(netns, tmp_path):
    """The paper's static scenario with the NMPC in the controller namespace (needs nmpc_node)."""
    import importlib.util
    assert importlib.util.find_spec("ballbot_control.nmpc_node") is not None, \
        "ballbot_control.nmpc_node is missing"
    summary = _run_across(netns, tmp_path, 15.0, "nmpc", timeout=600.0)
    assert summary["sim_time_s"] >= 14.9, summary
    assert summary["collision"] is False and summary["min_clearance_m"] >= 0.0, summary
    assert summary["final_error_m"] <= 0.1, summary
    assert summary["max_tilt_deg"] < 20.0, summary
    assert summary["veth_rx_bytes"]["controller"] > 1_000_000, summary
    print(f"\nnetns paper_static: {json.dumps({k: summary[k] for k in ('min_clearance_m', 'final_error_m', 'max_tilt_deg', 'real_time_factor', 'veth_rx_bytes')})}")
