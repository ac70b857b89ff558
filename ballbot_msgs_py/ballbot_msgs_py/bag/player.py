"""Replay a bag (directory or lone ``.mcap``) into a live graph.

The rclpy side of :mod:`~ballbot_msgs_py.bag.reader`.

Messages are published in log-time order, paced by the wall clock scaled by ``rate``, as the
serialized bytes stored in the bag (``Publisher.publish(bytes)``: no decode, no encode).

- QoS: per topic, one profile compatible with every recorded offer (reliable only if all were,
  transient-local only if all were), keep-last of at least ``depth`` (1000) so a burst is not
  dropped. Both the version-9 string enums and the older integer enums are understood; topics
  with no recorded QoS get reliable/volatile.
- ``clock``: publishes ``rosgraph_msgs/Clock`` on ``/clock`` with the bag time of the replay,
  before each message (at most every 1/``clock_rate`` s of bag time) and every 1/``clock_rate`` s
  of wall time while waiting, so ``use_sim_time`` nodes follow. A ``/clock`` topic recorded in the
  bag is then not replayed (the player's clock replaces it).
- Topics whose type cannot be imported (e.g. ``test_msgs``) are skipped with one warning each.
- ``wait_for_subscribers``: before starting, wait up to that many seconds until the publisher of
  every topic that has messages to play has matched a subscriber. At the end, reliable publishers wait (up to ``ack_timeout``) until
  everything sent is acknowledged, so the last messages are not lost when the process exits.
- Progress on stderr, only when it is a terminal.
"""

from __future__ import annotations

import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Callable

from ballbot_msgs_py.bag.reader import BagReader, reindex_hint
from ballbot_msgs_py.errors import BagError
from ballbot_msgs_py.node_runtime import install_stop_handlers, restore_handlers
from ballbot_msgs_py.stamps import split_ns

CLOCK_TOPIC = "/clock"


def _stderr(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


@dataclass
class PlayerOptions:
    rate: float = 1.0
    loop: bool = False
    topics: list[str] | None = None
    clock: bool = False
    clock_rate: float = 100.0
    start_offset: float = 0.0
    depth: int = 1000
    wait_for_subscribers: float = 0.0
    delay: float = 0.0
    ack_timeout: float = 5.0
    progress: bool | None = None       # None: only when stderr is a terminal
    partial: bool = False              # play the readable part of a damaged bag

    def check(self) -> None:
        if not self.rate > 0:
            raise BagError(f"--rate must be positive, got {self.rate}")
        if self.start_offset < 0:
            raise BagError(f"--start-offset must not be negative, got {self.start_offset}")
        if not self.clock_rate > 0:
            raise BagError(f"--clock-rate must be positive, got {self.clock_rate}")


@dataclass
class PlayStats:
    published: dict[str, int] = field(default_factory=dict)
    skipped: dict[str, str] = field(default_factory=dict)   # topic -> reason
    loops: int = 0
    clock_messages: int = 0
    interrupted: bool = False

    @property
    def total(self) -> int:
        return sum(self.published.values())


class BagPlayer:
    """Publish the messages of ``reader`` through ``node``. Call :meth:`play`."""

    def __init__(self, node, reader: BagReader, options: PlayerOptions, *,
                 log: Callable[[str], None] = _stderr):
        from ballbot_msgs_py.bag.ros_types import import_message_class, qos_from_offers

        options.check()
        self.node = node
        self.reader = reader
        self.options = options
        self.log = log
        self.stats = PlayStats()
        info = reader.info
        if info.needs_reindex and not options.partial:
            raise BagError(f"{info.path}: {reindex_hint(info)}, or use --partial to play the "
                           "readable part")
        known = {t.name for t in info.topics}
        if options.topics is not None:
            missing = [t for t in options.topics if t not in known]
            for name in missing:
                self.log(f"play: warning: topic {name} is not in the bag")
        self.publishers: dict[str, object] = {}
        for t in info.topics:
            if options.topics is not None and t.name not in options.topics:
                continue
            if options.clock and t.name == CLOCK_TOPIC:
                self.stats.skipped[t.name] = "replaced by the player's clock (--clock)"
                self.log("play: /clock from the bag is not replayed: --clock publishes it")
                continue
            if t.serialization_format != "cdr":
                self.stats.skipped[t.name] = f"serialization {t.serialization_format}"
                self.log(f"play: warning: skipping {t.name}: serialization format "
                         f"{t.serialization_format!r} is not cdr")
                continue
            cls = import_message_class(t.type) if t.type else None
            if cls is None:
                self.stats.skipped[t.name] = f"type {t.type or '?'} not installed"
                self.log(f"play: warning: skipping {t.name}: type {t.type or '(unknown)'} "
                         f"is not installed")
                continue
            qos = qos_from_offers(t.offered_qos_profiles, options.depth)
            self.publishers[t.name] = node.create_publisher(cls, t.name, qos)
            self.stats.published[t.name] = 0
        self._clock_pub = None
        if options.clock:
            from rclpy.qos import QoSProfile, ReliabilityPolicy
            from rosgraph_msgs.msg import Clock
            self._clock_cls = Clock
            self._clock_pub = node.create_publisher(
                Clock, CLOCK_TOPIC, QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
        self._progress = sys.stderr.isatty() if options.progress is None else options.progress

    # -- clock --------------------------------------------------------------------------------
    def _publish_clock(self, t_ns: int) -> None:
        from builtin_interfaces.msg import Time
        sec, nanosec = split_ns(t_ns)
        msg = self._clock_cls(clock=Time(sec=sec, nanosec=nanosec))
        self._clock_pub.publish(msg)
        self.stats.clock_messages += 1

    # -- playback -----------------------------------------------------------------------------
    def _wait_for_subscribers(self, stop: threading.Event) -> None:
        timeout = self.options.wait_for_subscribers
        if timeout <= 0 or not self.publishers:
            return
        deadline = time.monotonic() + timeout
        counts = {t.name: t.message_count for t in self.reader.info.topics}
        pubs = [(n, p) for n, p in self.publishers.items() if counts.get(n, 0) > 0]
        while not stop.is_set():
            waiting = [n for n, p in pubs if p.get_subscription_count() == 0]
            if not waiting:
                # matching is seen by the publisher a moment before the reader side is ready
                time.sleep(0.2)
                return
            if time.monotonic() >= deadline:
                self.log(f"play: warning: no subscriber for {', '.join(waiting)} after "
                         f"{timeout:g} s; playing anyway")
                return
            time.sleep(0.02)

    def play(self, stop: threading.Event | None = None) -> PlayStats:
        """Play (and loop, if asked) until the end or until ``stop`` is set."""
        stop = stop or threading.Event()
        info = self.reader.info
        if not self.publishers:
            self.log("play: nothing to play (no playable topic)")
            return self.stats
        self._wait_for_subscribers(stop)
        if self.options.delay > 0:
            stop.wait(self.options.delay)
        if info.start_ns is None:
            self.log("play: the bag holds no messages")
            return self.stats
        t_start = info.start_ns + int(round(self.options.start_offset * 1e9))
        t_end = info.end_ns if info.end_ns is not None else t_start
        try:
            while not stop.is_set():
                self._play_once(stop, t_start, t_end)
                self.stats.loops += 1
                if not self.options.loop or stop.is_set():
                    break
        finally:
            if self._progress:
                sys.stderr.write("\n")
                sys.stderr.flush()
            self._wait_acked()
        self.stats.interrupted = stop.is_set()
        return self.stats

    def _play_once(self, stop: threading.Event, t_start: int, t_end: int) -> None:
        opts = self.options
        rate = opts.rate
        clock_period_ns = int(1e9 / opts.clock_rate)
        clock_wall_period = 1.0 / opts.clock_rate
        last_clock = None
        published = self.stats.published
        pubs = self.publishers
        wall0 = time.monotonic()
        next_progress = wall0
        count = 0
        if self._clock_pub is not None:
            self._publish_clock(t_start)
            last_clock = t_start
        topics = list(pubs)
        for msg in self.reader.messages(topics=topics, start_ns=t_start):
            due = wall0 + (msg.log_time - t_start) / 1e9 / rate
            while True:
                now = time.monotonic()
                if stop.is_set():
                    return
                remaining = due - now
                if remaining <= 0:
                    break
                step = min(remaining, 0.1)
                if self._clock_pub is not None:
                    step = min(step, clock_wall_period)
                if step > 0.0015:
                    time.sleep(step - 0.0005)
                elif step > 0:
                    time.sleep(0)  # yield; the remaining fraction of a millisecond is spun
                if self._clock_pub is not None:
                    t_now = t_start + int((time.monotonic() - wall0) * rate * 1e9)
                    t_now = min(t_now, msg.log_time)
                    if last_clock is None or t_now - last_clock >= clock_period_ns:
                        self._publish_clock(t_now)
                        last_clock = t_now
                if self._progress and now >= next_progress:
                    self._show_progress(t_start, t_end, msg.log_time, count)
                    next_progress = now + 0.2
            if self._clock_pub is not None and (last_clock is None
                                                or msg.log_time - last_clock >= clock_period_ns):
                self._publish_clock(msg.log_time)
                last_clock = msg.log_time
            pubs[msg.topic].publish(msg.data)
            published[msg.topic] += 1
            count += 1
            if self._progress and time.monotonic() >= next_progress:
                self._show_progress(t_start, t_end, msg.log_time, count)
                next_progress = time.monotonic() + 0.2
        if self._clock_pub is not None and last_clock is not None and last_clock < t_end:
            self._publish_clock(t_end)
        if self._progress:
            self._show_progress(t_start, t_end, t_end, count)

    def _show_progress(self, t_start: int, t_end: int, t_now: int, count: int) -> None:
        total = max(0, t_end - t_start) / 1e9
        done = max(0, t_now - t_start) / 1e9
        sys.stderr.write(f"\r[play] {done:8.3f} / {total:.3f} s  {count} msgs  "
                         f"x{self.options.rate:g}  loop {self.stats.loops + 1}   ")
        sys.stderr.flush()

    def _wait_acked(self) -> None:
        from rclpy.duration import Duration
        deadline = time.monotonic() + self.options.ack_timeout
        for pub in list(self.publishers.values()) + ([self._clock_pub] if self._clock_pub else []):
            left = deadline - time.monotonic()
            if left <= 0:
                break
            try:
                pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9)))
            except Exception:  # noqa: BLE001 - best effort publishers, shut-down context
                pass

    def close(self) -> None:
        for pub in list(self.publishers.values()) + ([self._clock_pub] if self._clock_pub else []):
            try:
                self.node.destroy_publisher(pub)
            except Exception:  # noqa: BLE001
                pass
        self.publishers = {}
        self._clock_pub = None


def run_player(path, options: PlayerOptions, stop: threading.Event | None = None, *,
               log: Callable[[str], None] = _stderr, install_signal_handlers: bool = True,
               ros_args: list[str] | None = None) -> PlayStats:
    """Open ``path`` and play it in this process with its own rclpy context."""
    import os

    import rclpy
    from rclpy.signals import SignalHandlerOptions

    options.check()
    reader = BagReader(path)            # bag errors before touching ROS
    for p in reader.info.problems:
        log(f"play: note: {p}")
    stop = stop or threading.Event()
    previous = install_stop_handlers(stop, install_signal_handlers)
    context = rclpy.Context()
    rclpy.init(args=["bag_player"] + list(ros_args or []), context=context,
               signal_handler_options=SignalHandlerOptions.NO)
    node = None
    player = None
    try:
        node = rclpy.create_node(f"ballbot_bag_player_{os.getpid()}", context=context,
                                 enable_rosout=False, start_parameter_services=False)
        player = BagPlayer(node, reader, options, log=log)
        stats = player.play(stop)
    except KeyboardInterrupt:
        stats = player.stats if player is not None else PlayStats()
        stats.interrupted = True
    finally:
        if player is not None:
            player.close()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown(context=context)
        restore_handlers(previous)
    return stats
