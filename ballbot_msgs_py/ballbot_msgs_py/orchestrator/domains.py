"""A private ROS_DOMAIN_ID per run: find a free domain and hold it for the run's lifetime.

Pure standard library (no rclpy). A domain is *taken* when

* another ballbot run holds its lock: ``flock`` on ``<lock dir>/domain-<id>.lock``, where the
  lock dir is ``${XDG_RUNTIME_DIR:-/tmp}/ballbot-domains-<uid>``. The kernel drops the lock when
  the last file descriptor is closed, so a killed run frees its domain by itself; the
  orchestrator passes the descriptor to its children, so the domain stays taken until the last
  of them is gone;
* or any DDS participant uses it already (a node or a ``ros2`` command outside ballbot): its
  UDP ports are bound. RTPS gives domain ``d`` the ports ``7400 + 250 d`` .. ``+ 249`` (port
  base 7400, domain gain 250; participant ``p`` binds ``7410 + 250 d + 2 p`` and the next one),
  read from ``/proc/net/udp`` and ``/proc/net/udp6``.

The default range is 1..101: domain 0 is everyone's default, and above 101 the ports of a domain
reach into Linux's ephemeral port range (32768 and up), where they may collide with any
program's (the ROS 2 documentation's advice). ``BALLBOT_DOMAIN_RANGE=A-B`` narrows it (the test
suite gives each session its own). :func:`acquire_domain` is the one entry point; the
campaign runner may use it as well.
"""

from __future__ import annotations

import dataclasses
import fcntl
import os
import tempfile
from pathlib import Path

from ballbot_msgs_py.errors import ConfigError

#: ids a run may pick by default (ROS 2: 0..101 are free of ephemeral-port clashes on Linux; 0
#: is the default of every ROS program, so not private).
DEFAULT_RANGE = (1, 101)
MAX_DOMAIN_ID = 232
RANGE_ENV = "BALLBOT_DOMAIN_RANGE"
PORT_BASE, DOMAIN_GAIN = 7400, 250


def lock_dir() -> Path:
    """The folder of the per-domain lock files (per user, per host); created on demand."""
    base = os.environ.get("XDG_RUNTIME_DIR") or tempfile.gettempdir()
    path = Path(base) / f"ballbot-domains-{os.getuid()}"
    path.mkdir(parents=True, exist_ok=True)
    return path


def domain_range(text: str | None = None) -> tuple[int, int]:
    """The inclusive id range to choose from: ``text`` or $BALLBOT_DOMAIN_RANGE ("A-B" or "A")."""
    text = os.environ.get(RANGE_ENV, "") if text is None else text
    if not text.strip():
        return DEFAULT_RANGE
    parts = text.strip().split("-")
    try:
        low, high = (int(parts[0]), int(parts[-1])) if len(parts) <= 2 else (None, None)
    except ValueError:
        low = high = None
    if low is None or not 0 <= low <= high <= MAX_DOMAIN_ID:
        raise ConfigError(f"{RANGE_ENV}={text!r}: expected A-B with 0 <= A <= B <= {MAX_DOMAIN_ID}")
    return low, high


def bound_udp_ports() -> set[int]:
    """Local UDP ports bound on this host (this network namespace)."""
    ports = set()
    for table in ("/proc/net/udp", "/proc/net/udp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            fields = line.split()
            if len(fields) > 1 and ":" in fields[1]:
                ports.add(int(fields[1].rsplit(":", 1)[1], 16))
    return ports


def dds_in_use(domain_id: int, ports: set[int] | None = None) -> bool:
    """True when a UDP port of ``domain_id``'s RTPS block is bound (a participant is there)."""
    ports = bound_udp_ports() if ports is None else ports
    low = PORT_BASE + DOMAIN_GAIN * domain_id
    return any(low <= p < low + DOMAIN_GAIN for p in ports)


@dataclasses.dataclass
class DomainLease:
    """A domain held by this process: keep it (and ``fd``) open for the run's lifetime."""

    domain_id: int
    fd: int
    path: Path

    def release(self) -> None:
        if self.fd >= 0:
            os.close(self.fd)
            self.fd = -1

    def __enter__(self) -> "DomainLease":
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def _try_lock(domain_id: int) -> DomainLease | None:
    path = lock_dir() / f"domain-{domain_id}.lock"
    fd = os.open(path, os.O_CREAT | os.O_RDWR, 0o600)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        return None
    os.ftruncate(fd, 0)
    os.write(fd, f"{os.getpid()}\n".encode())  # who holds it, for the error message
    return DomainLease(domain_id, fd, path)


def _holder(domain_id: int) -> str:
    try:
        pid = (lock_dir() / f"domain-{domain_id}.lock").read_text().strip()
    except OSError:
        pid = ""
    return f"another ballbot run (pid {pid})" if pid.isdigit() else "another ballbot run"


def acquire_domain(explicit: int | None = None, id_range: tuple[int, int] | None = None
                   ) -> DomainLease:
    """Lock a free domain and return its lease; ConfigError (one line) when there is none.

    Parameters
    ----------
    explicit : int, optional
        The domain the user asked for (``--domain-id``): locked if another ballbot run does not
        hold it (a DDS participant already there is the user's business: they asked for it).
    id_range : (int, int), optional
        Inclusive range to choose from (default: :func:`domain_range`). The lowest id that is
        neither locked nor used by a DDS participant wins.
    """
    if explicit is not None:
        if not 0 <= explicit <= MAX_DOMAIN_ID:
            raise ConfigError(f"--domain-id: must be in 0..{MAX_DOMAIN_ID}, got {explicit}")
        lease = _try_lock(explicit)
        if lease is None:
            raise ConfigError(f"--domain-id {explicit}: in use by {_holder(explicit)}; choose "
                              "another, or leave --domain-id out to get a free one")
        return lease
    low, high = id_range or domain_range()
    ports = bound_udp_ports()
    busy = []
    for domain_id in range(low, high + 1):
        if dds_in_use(domain_id, ports):
            busy.append(domain_id)
            continue
        lease = _try_lock(domain_id)
        if lease is not None:
            if dds_in_use(domain_id):  # someone started there since we looked
                lease.release()
                busy.append(domain_id)
                continue
            return lease
        busy.append(domain_id)
    raise ConfigError(f"no free ROS domain in {low}..{high} (all {len(busy)} taken by other runs "
                      f"or DDS participants); pass --domain-id N, or set {RANGE_ENV}=A-B")
