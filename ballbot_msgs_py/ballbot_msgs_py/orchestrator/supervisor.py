"""Start node processes, watch them, and stop them all: the orchestrator's process supervision.

Pure standard library (no rclpy). Every child runs in its own session (process group), with its
stdout/stderr in ``LOG_DIR/<name>.log``, so that stopping a child also stops anything it spawned
and a terminal Ctrl-C reaches only the orchestrator, which then stops the children in order.

Stopping escalates per process group: SIGINT (the nodes' clean shutdown), then SIGTERM, then
SIGABRT to the child itself, then SIGKILL to the group so no grandchild survives. Every child
runs with ``PYTHONFAULTHANDLER=1`` and without core files, so the SIGABRT writes the Python
stack of each of its threads to its log before it dies (faulthandler writes from the signal
handler, without the GIL, so a child wedged inside a C call shows where):
:meth:`Supervisor.stop_all` keeps the children it had to abort, and :func:`abort_stacks` reads
their stacks back.

Should the supervisor itself die (SIGKILL, the OOM killer), every child gets SIGTERM from the
kernel (parent-death signal, :mod:`ballbot_msgs_py.lifeline`) and, through ``BALLBOT_PARENT_PID``,
knows to SIGKILL its own process group if that does not stop it within a second. Start children
from the thread that lives longest (the main thread): the death signal follows the forking thread.
"""

from __future__ import annotations

import dataclasses
import os
import resource
import signal
import subprocess
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

from ballbot_msgs_py import lifeline


def describe_exit(returncode: int | None) -> str:
    """``'exit code 3'`` or ``'killed by SIGKILL (exit code -9)'``."""
    if returncode is None:
        return "still running"
    if returncode < 0:
        try:
            name = signal.Signals(-returncode).name
        except ValueError:
            name = f"signal {-returncode}"
        return f"killed by {name} (exit code {returncode})"
    return f"exit code {returncode}"


#: Wall seconds between a stubborn child's SIGABRT (its stacks to its log) and its SIGKILL.
ABORT_GRACE_S = 0.5
#: faulthandler's first line on a fatal signal: where a child's stacks start in its log.
FAULTHANDLER_MARK = "Fatal Python error: Aborted"


def abort_stacks(child: "Child", lines: int = 40) -> str:
    """The Python stacks an aborted child wrote to its log ('' if none: it was stopped, or
    wedged before the interpreter ran), at most ``lines`` lines."""
    if child.log_path is None or not child.log_path.exists():
        return ""
    text = child.log_path.read_text(errors="replace")
    start = text.rfind(FAULTHANDLER_MARK)
    if start < 0:
        return ""
    return "\n".join(text[start:].strip().splitlines()[:lines])


def _child_preexec(die_with_parent):
    def preexec() -> None:
        resource.setrlimit(resource.RLIMIT_CORE, (0, 0))   # the abort writes no core file
        if die_with_parent is not None:
            die_with_parent()
    return preexec


def death_message(child: "Child") -> str:
    """``node NAME died (exit code N); last log lines: ...`` for a child that has exited."""
    tail = child.log_tail(3)
    text = f"node {child.name} died ({describe_exit(child.poll())})"
    return text + (f"; last log lines:\n{tail}" if tail else "")


@dataclasses.dataclass
class Child:
    """One supervised process.

    Attributes
    ----------
    name : str
        Human name used in messages (e.g. ``nmpc_node`` or ``robot1/nmpc_node``).
    argv : list of str
        The command line.
    popen : subprocess.Popen
    log_path : Path or None
        Where its stdout and stderr go.
    """

    name: str
    argv: list[str]
    popen: subprocess.Popen
    log_path: Path | None = None

    @property
    def pid(self) -> int:
        return self.popen.pid

    def poll(self) -> int | None:
        return self.popen.poll()

    def log_tail(self, lines: int = 5) -> str:
        """Last ``lines`` lines of the child's log ('' when there is none)."""
        if self.log_path is None or not self.log_path.exists():
            return ""
        text = self.log_path.read_text(errors="replace").strip().splitlines()
        return "\n".join(text[-lines:])


class Supervisor:
    """A set of child processes started, watched and stopped together.

    Parameters
    ----------
    log_dir : path or None
        Directory for ``<name>.log`` files; None sends output to ours.
    env : mapping, optional
        Environment of every child (default: ours).
    cwd : path, optional
        Working directory of every child.
    pass_fds : sequence of int
        Descriptors every child keeps open (the run's domain lock: held until the last child is
        gone, however the supervisor died).
    """

    def __init__(self, log_dir: str | Path | None = None, env: Mapping[str, str] | None = None,
                 cwd: str | Path | None = None, pass_fds: Sequence[int] = ()):
        self.log_dir = Path(log_dir) if log_dir is not None else None
        if self.log_dir is not None:
            self.log_dir.mkdir(parents=True, exist_ok=True)
        self.env = dict(os.environ if env is None else env)
        self.cwd = cwd
        self.pass_fds = tuple(pass_fds)
        self.children: list[Child] = []
        self.aborted: list[Child] = []   # children stop_all had to SIGABRT (stacks in their logs)

    def start(self, name: str, argv: Sequence[str], env: Mapping[str, str] | None = None,
              nice: int = 0) -> Child:
        """Start ``argv`` as its own process group; return the :class:`Child`.

        ``nice`` > 0 lowers its CPU priority (``nice -n``), for work that must not delay the
        control chain on a small machine (the recorder).
        """
        if nice:
            argv = ["nice", "-n", str(int(nice)), *argv]
        full_env = dict(self.env)
        if env:
            full_env.update(env)
        full_env[lifeline.PARENT_PID_ENV] = str(os.getpid())
        full_env["PYTHONFAULTHANDLER"] = "1"
        log_path = None
        if self.log_dir is not None:
            log_path = self.log_dir / (name.strip("/").replace("/", "__") + ".log")
            out = open(log_path, "wb")
        else:
            out = None
        try:
            popen = subprocess.Popen(list(argv), cwd=self.cwd, env=full_env, stdout=out,
                                     stderr=subprocess.STDOUT if out is not None else None,
                                     stdin=subprocess.DEVNULL, start_new_session=True,
                                     preexec_fn=_child_preexec(
                                         lifeline.die_with_parent(signal.SIGTERM)),
                                     pass_fds=self.pass_fds)
        finally:
            if out is not None:
                out.close()
        child = Child(name, list(argv), popen, log_path)
        self.children.append(child)
        return child

    def running(self) -> list[Child]:
        return [c for c in self.children if c.poll() is None]

    def exited(self) -> list[Child]:
        """Children that have ended, in start order."""
        return [c for c in self.children if c.poll() is not None]

    def _abort_one(self, child: Child) -> None:
        """SIGABRT the child itself (its stacks to its log), once in :attr:`aborted`."""
        try:
            os.kill(child.pid, signal.SIGABRT)
        except ProcessLookupError:
            return
        if child not in self.aborted:
            self.aborted.append(child)

    def abort(self, children: Sequence[Child]) -> None:
        """SIGABRT ``children`` (their stacks to their logs) and wait up to ABORT_GRACE_S."""
        for c in children:
            self._abort_one(c)
        deadline = time.monotonic() + ABORT_GRACE_S
        while any(c.poll() is None for c in children) and time.monotonic() < deadline:
            time.sleep(0.02)

    def stop(self, child: Child, timeout: float = 3.0) -> int | None:
        """Stop one child's process group (SIGINT, SIGTERM, SIGABRT, SIGKILL); return its exit
        code."""
        self.stop_all(timeout, order=[child])
        return child.poll()

    def stop_all(self, timeout: float = 3.0, order: Sequence[Child] | None = None,
                 timeouts: Mapping[str, float] | None = None) -> None:
        """Stop children at once: SIGINT to all, then per child SIGTERM, SIGABRT and SIGKILL.

        Parameters
        ----------
        timeout : float
            Wall seconds a child gets after SIGINT before SIGTERM; one more second before
            SIGABRT (recorded in :attr:`aborted`), ``ABORT_GRACE_S`` more before SIGKILL.
        order : sequence of Child, optional
            The children to stop, signalled in this order (default: all, newest first).
        timeouts : {name: seconds}, optional
            Per-child SIGINT grace overriding ``timeout`` (e.g. longer for a recorder that
            finalizes a file).
        """
        children = list(reversed(self.children)) if order is None else list(order)
        timeouts = dict(timeouts or {})
        t0 = time.monotonic()
        stage = {id(c): 0 for c in children}
        for c in children:
            if c.poll() is None:
                self._signal_group(c, signal.SIGINT)
        while True:
            alive = [c for c in children if c.poll() is None]
            if not alive:
                break
            now = time.monotonic() - t0
            for c in alive:
                grace = timeouts.get(c.name, timeout)
                if stage[id(c)] == 0 and now >= grace:
                    self._signal_group(c, signal.SIGTERM)
                    stage[id(c)] = 1
                elif stage[id(c)] == 1 and now >= grace + 1.0:
                    self._abort_one(c)
                    stage[id(c)] = 2
                elif stage[id(c)] == 2 and now >= grace + 1.0 + ABORT_GRACE_S:
                    self._signal_group(c, signal.SIGKILL)
                    stage[id(c)] = 3
            if all(stage[id(c)] == 3 for c in alive) and now > max(
                    timeouts.get(c.name, timeout) for c in alive) + 2.0 + ABORT_GRACE_S:
                break
            time.sleep(0.02)
        for c in children:  # grandchildren left in the group, and reap
            self._signal_group(c, signal.SIGKILL)
            try:
                c.popen.wait(1.0)
            except subprocess.TimeoutExpired:
                pass

    @staticmethod
    def _signal_group(child: Child, sig: int) -> None:
        try:
            os.killpg(child.pid, sig)
        except (ProcessLookupError, PermissionError):
            pass


def wait_any(children: Sequence[Child], timeout: float) -> Child | None:
    """Wait up to ``timeout`` s for any of ``children`` to exit; return it, or None."""
    deadline = time.monotonic() + timeout
    while True:
        for c in children:
            if c.poll() is not None:
                return c
        if time.monotonic() >= deadline:
            return None
        time.sleep(0.02)
