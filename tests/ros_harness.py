"""Start and stop real ROS node processes for tests, isolated per run.

Every test session picks one ``ROS_DOMAIN_ID`` (``BALLBOT_TEST_DOMAIN`` if set, else derived from
the pid) and localhost-only discovery, so concurrent runs on one machine never see each other.
Processes are started in their own process group and always reaped; :func:`assert_no_leftovers`
checks that none survives.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
CONFIG = REPO / "config"


def choose_domain_id() -> int:
    """The domain of this test session: BALLBOT_TEST_DOMAIN, else 1 + pid % 200."""
    explicit = os.environ.get("BALLBOT_TEST_DOMAIN")
    if explicit:
        return int(explicit)
    return 1 + os.getpid() % 200


def isolate_environment(domain_id: int | None = None) -> int:
    """Set this process's ROS environment to an isolated domain; return the domain id."""
    domain = choose_domain_id() if domain_id is None else domain_id
    os.environ["ROS_DOMAIN_ID"] = str(domain)
    # `ballbot run` without --domain-id picks a free domain of its own; in a test session it
    # uses the session's (the tests look at the run's processes and topics there)
    os.environ["BALLBOT_DOMAIN_ID"] = str(domain)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ.pop("ROS_LOCALHOST_ONLY", None)
    return domain


class NodeProcess:
    """One node as an OS process: ``python -m MODULE ARGS``, with logs captured to files.

    ``command`` replaces ``python -m MODULE`` (an installed executable, e.g.
    ``install/ballbot_sim/lib/ballbot_sim/sim_node``); ``env`` entries override the session's.
    """

    _all: list["NodeProcess"] = []

    def __init__(self, module: str, args: list[str], log_dir: Path, name: str | None = None,
                 env: dict[str, str] | None = None, command: list[str] | None = None):
        self.name = name or module.rsplit(".", 1)[-1]
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.stdout_path = self.log_dir / f"{self.name}.out"
        self.stderr_path = self.log_dir / f"{self.name}.err"
        full_env = dict(os.environ)
        full_env["PYTHONUNBUFFERED"] = "1"
        full_env["PYTHONPATH"] = str(REPO) + os.pathsep + full_env.get("PYTHONPATH", "")
        if env:
            full_env.update(env)
        self._out = open(self.stdout_path, "wb")
        self._err = open(self.stderr_path, "wb")
        self.popen = subprocess.Popen(
            [*(command or [sys.executable, "-m", module]), *args], cwd=REPO, env=full_env,
            stdout=self._out, stderr=self._err, start_new_session=True)
        NodeProcess._all.append(self)

    @property
    def pid(self) -> int:
        return self.popen.pid

    def alive(self) -> bool:
        return self.popen.poll() is None

    def stderr_text(self) -> str:
        if not self._err.closed:     # readable after stop() too
            self._err.flush()
        return self.stderr_path.read_text(errors="replace")

    def stdout_text(self) -> str:
        if not self._out.closed:
            self._out.flush()
        return self.stdout_path.read_text(errors="replace")

    def logs(self) -> str:
        return self.stdout_text() + self.stderr_text()

    def stop(self, timeout: float = 5.0) -> int | None:
        """SIGINT, then SIGTERM, then SIGKILL the whole process group; return the exit code."""
        for sig, wait in ((signal.SIGINT, timeout), (signal.SIGTERM, 2.0), (signal.SIGKILL, 2.0)):
            if self.popen.poll() is not None:
                break
            try:
                os.killpg(self.popen.pid, sig)
            except ProcessLookupError:
                break
            try:
                self.popen.wait(wait)
            except subprocess.TimeoutExpired:
                continue
        try:  # the group may hold children of the node
            os.killpg(self.popen.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        self._out.close()
        self._err.close()
        return self.popen.returncode

    @classmethod
    def stop_all(cls) -> None:
        for proc in cls._all:
            proc.stop()
        cls._all.clear()


def wait_until(predicate, timeout: float, interval: float = 0.02) -> bool:
    """Poll ``predicate`` until it is true or ``timeout`` s of wall time pass."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(interval)
    return bool(predicate())


def session_processes():
    """``(pid, argv)`` of every other process in this test session's ROS domain (from /proc)."""
    me = os.getpid()
    marker = f"ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID')}".encode()
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == me:
            continue
        try:
            argv = (entry / "cmdline").read_bytes().split(b"\0")
            environ = (entry / "environ").read_bytes().split(b"\0")
        except OSError:
            continue
        if marker in environ:
            yield int(entry.name), [a.decode(errors="replace") for a in argv if a]


def pids_of(module: str) -> list[int]:
    """Pids of ``python -m module`` processes of this test session's ROS domain."""
    return [pid for pid, argv in session_processes() if "-m" in argv and module in argv]


def assert_no_leftovers(marker: str = str(REPO)) -> None:
    """Fail if any process of this session's domain started with ``-m ballbot_...`` survives."""
    left = [f"{pid}: {' '.join(argv)}" for pid, argv in session_processes()
            if "-m ballbot_" in " ".join(argv) or "/lib/ballbot_" in " ".join(argv)]
    assert not left, "processes left behind:\n" + "\n".join(left)


@contextlib.contextmanager
def probe_node(name: str):
    """A test's own rclpy node and single-threaded executor, shut down on exit."""
    import rclpy
    import rclpy.executors

    rclpy.init()
    node = rclpy.create_node(name)
    executor = rclpy.executors.SingleThreadedExecutor()
    executor.add_node(node)
    try:
        yield node, executor
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()


def spin_until(executor, predicate, timeout: float) -> bool:
    """Spin ``executor`` until ``predicate()`` is true or ``timeout`` s of wall time pass."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        executor.spin_once(timeout_sec=0.01)
    return bool(predicate())


def spin_node_until_shutdown(node) -> int:
    """Spin a helper node on the project's executor until SIGINT/SIGTERM; returns 0."""
    import rclpy
    from rclpy.executors import ExternalShutdownException

    from ballbot_msgs_py.node_runtime import make_executor, spin_until_shutdown

    executor = make_executor()
    executor.add_node(node)
    try:
        spin_until_shutdown(executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0
