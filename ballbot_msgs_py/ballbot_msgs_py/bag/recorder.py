"""Record live topics into a rosbag2 MCAP bag (rclpy side of :mod:`~ballbot_msgs_py.bag.writer`).

:class:`BagRecorder` attaches to any node: it subscribes with ``raw=True`` to the chosen topics
(or all of them), polls the graph every ``poll_interval`` seconds for new ones, records each
topic's offered QoS (``get_publishers_info_by_topic``) and type hash into its channel, and writes
the serialized bytes untouched as they arrive. ``logTime`` is the middleware receive time (the
node's sim time under ``use_sim_time``), ``publishTime`` the publisher's source timestamp.

A topic is subscribed once it has a publisher, so its QoS is known: reliable if every publisher
offers reliable (else best effort), transient-local if every publisher does, keep-last ``depth``
(1000 by default). Types that cannot be imported are skipped with one warning.

Throughput: each subscription callback also drains everything else already queued on its
subscription (``take_message`` until empty), so one executor wake-up handles a burst.
:func:`run_recorder` without sim time does not use an executor at all: every ``take_interval``
seconds it takes whatever each subscription holds (:meth:`BagRecorder.drain_all`), which costs
a few percent of a core where an executor's wake-up per message cost half of one (about 1,000
messages/s from a run; the receive time comes from the middleware, so it is not coarsened).
On a stop it keeps taking until the topics have been quiet for ``SETTLE_QUIET_S`` (at most
``SETTLE_LIMIT_S``), so what was published just before the stop is not left in the middleware.
rclpy's
EventsExecutor (rclpy 7.1.6) fails with ``SystemError`` on callbacks that take the message info,
which ``publishTime`` needs, so the default executor is the single-threaded one;
``with_message_info=False`` gives one-argument callbacks that work under the EventsExecutor
(then ``logTime`` is the callback time and ``publishTime`` equals it).

:func:`run_recorder` owns an rclpy context and spins until stopped, for the CLI (``orchestrate.py
record``) and for anyone who wants a recorder in-process.
"""

from __future__ import annotations

import os
import re
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from ballbot_msgs_py.bag.writer import DEFAULT_CHUNK_SIZE, DEFAULT_FLUSH_INTERVAL, BagWriter
from ballbot_msgs_py.errors import BagError
from ballbot_msgs_py.node_runtime import install_stop_handlers, restore_handlers


#: Wall seconds an orphaned recorder gets to finalize its bag before it is SIGKILLed.
RECORDER_STOP_GRACE_S = 1.5
#: After a stop the recorder keeps taking until nothing has arrived for SETTLE_QUIET_S, at most
#: SETTLE_LIMIT_S: what was published just before the stop can still be in the middleware
#: (a niced recorder under load lags its publishers), and it belongs in the bag.
SETTLE_QUIET_S = 0.05
SETTLE_LIMIT_S = 0.5


def _stderr(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


@dataclass
class RecorderOptions:
    """What to record and how. ``topics`` empty and ``all_topics`` False records nothing."""

    output: Path
    topics: list[str] = field(default_factory=list)
    all_topics: bool = False
    include_hidden: bool = False
    exclude: str | None = None          # regular expression on topic names
    use_sim_time: bool = False
    duration: float | None = None       # wall seconds, None = until stopped
    chunk_size: int = DEFAULT_CHUNK_SIZE
    flush_interval: float = DEFAULT_FLUSH_INTERVAL
    compression: str | None = None
    poll_interval: float = 0.5
    depth: int = 1000
    take_interval: float = 0.01         # wall seconds between drains (without sim time)


@dataclass
class _Topic:
    name: str
    type: str
    record: object
    subscription: object = None
    received: int = 0


class BagRecorder:
    """Record topics seen by ``node`` into a new bag. Call :meth:`close` to finalize it.

    ``node`` must be spun by an executor in one thread (the callbacks write to the bag).
    """

    def __init__(self, node, options: RecorderOptions, *, log: Callable[[str], None] = _stderr,
                 with_message_info: bool = True):
        self.node = node
        self.options = options
        self.log = log
        self.with_message_info = with_message_info
        self._exclude = re.compile(options.exclude) if options.exclude else None
        self._wanted = {self._resolve(t) for t in options.topics}
        self.writer = BagWriter(options.output, chunk_size=options.chunk_size,
                                flush_interval=options.flush_interval,
                                compression=options.compression)
        self.topics: dict[str, _Topic] = {}
        self._skipped: set[str] = set()
        self._lock = threading.Lock()
        self._closed = False
        self._error: BaseException | None = None
        self._waiting_for_clock = options.use_sim_time
        self._discovery_timer = node.create_timer(options.poll_interval, self.discover)
        self._flush_timer = node.create_timer(max(0.05, options.flush_interval / 2),
                                              self.poll_writer)
        self.log(f"record: writing {self.writer.mcap_path}")
        self.discover()

    # -- topic selection ----------------------------------------------------------------------
    def _resolve(self, name: str) -> str:
        try:
            return self.node.resolve_topic_name(name)
        except Exception:  # noqa: BLE001 - older rclpy, or an invalid name (reported later)
            return name if name.startswith("/") else "/" + name

    def _selected(self, name: str) -> bool:
        if self._wanted and name in self._wanted:
            return True
        if not self.options.all_topics:
            return False
        if self._exclude is not None and self._exclude.search(name):
            return False
        if not self.options.include_hidden:
            from rclpy.topic_or_service_is_hidden import topic_or_service_is_hidden
            if topic_or_service_is_hidden(name):
                return False
        return True

    def discover(self) -> None:
        """Subscribe to selected topics that have appeared since the last call."""
        if self._closed:
            return
        if self._waiting_for_clock:
            if self.node.get_clock().now().nanoseconds == 0:
                return
            self._waiting_for_clock = False
            self.log("record: sim time /clock found, recording")
        from ballbot_msgs_py.bag.ros_types import import_message_class

        for name, types in self.node.get_topic_names_and_types():
            if name in self.topics or name in self._skipped or not self._selected(name):
                continue
            infos = self.node.get_publishers_info_by_topic(name)
            infos = [i for i in infos if i.node_name != self.node.get_name()
                     or i.node_namespace != self.node.get_namespace()]
            if not infos:
                continue  # wait for a publisher, so that its offered QoS is known
            type_name = types[0]
            if len(types) > 1:
                self.log(f"record: warning: {name} has several types {types}; recording {type_name}")
            cls = import_message_class(type_name)
            if cls is None:
                self._skipped.add(name)
                self.log(f"record: warning: skipping {name}: type {type_name} is not installed")
                continue
            self._subscribe(name, type_name, cls, infos)

    def _subscribe(self, name: str, type_name: str, cls, infos) -> None:
        from ballbot_msgs_py.bag.ros_types import describe_qos, profile_from_qos, qos_from_offers

        profiles = [profile_from_qos(i.qos_profile) for i in infos]
        type_hash = ""
        for i in infos:
            h = str(getattr(i, "topic_type_hash", "") or "")
            if h.startswith("RIHS"):
                type_hash = h
                break
        with self._lock:
            record = self.writer.add_topic(name, type_name, offered_qos_profiles=profiles,
                                           type_hash=type_hash)
        topic = _Topic(name, type_name, record)
        qos = qos_from_offers(profiles, self.options.depth)
        callback = self._make_callback(topic)
        topic.subscription = self.node.create_subscription(cls, name, callback, qos, raw=True)
        self.topics[name] = topic
        self.log(f"record: subscribed to {name} [{type_name}] ({describe_qos(qos)})")

    def _make_callback(self, topic: _Topic):
        writer = self.writer
        record = topic.record
        clock = self.node.get_clock()
        sim = self.options.use_sim_time
        lock = self._lock

        def write(data: bytes, info: dict | None) -> None:
            if info is None:
                now = clock.now().nanoseconds if sim else time.time_ns()
                log_time = publish_time = now
            else:
                log_time = clock.now().nanoseconds if sim else info["received_timestamp"]
                publish_time = info["source_timestamp"]
            with lock:
                if not self._closed:
                    writer.write(record, data, log_time, publish_time)
                    topic.received += 1

        def drain() -> None:
            for data, info in _take_queued(topic):
                write(data, info)

        def guarded(data, info) -> None:
            if self._error is not None:
                return
            try:
                write(data, info)
                if info is not None:
                    drain()
            except Exception as exc:  # noqa: BLE001 - e.g. a full disk: the spin loop stops
                self._error = exc

        if self.with_message_info:
            def callback(data, info):
                guarded(data, info)
        else:
            def callback(data):
                guarded(data, None)
        return callback

    def drain_all(self) -> int:
        """Write everything queued on every subscription, in receive order; return the count.

        For a loop without an executor (the callbacks then never run). Receive order holds
        within one drain; a message received during the drain may come before the last of it.
        """
        if self._error is not None or self._closed:
            return 0
        batch = []
        try:
            for topic in list(self.topics.values()):
                for data, info in _take_queued(topic):
                    batch.append((info["received_timestamp"], info["source_timestamp"], topic,
                                  data))
            batch.sort(key=lambda item: item[0])
            with self._lock:
                if self._closed:
                    return 0
                for log_time, publish_time, topic, data in batch:
                    self.writer.write(topic.record, data, log_time, publish_time)
                    topic.received += 1
        except Exception as exc:  # noqa: BLE001 - e.g. a full disk: the loop stops
            self._error = exc
        return len(batch)

    def poll_writer(self) -> None:
        """Flush the open chunk if it is due (the flush timer's work, for loops without one)."""
        with self._lock:
            if not self._closed:
                self.writer.poll()

    # -- results ------------------------------------------------------------------------------
    @property
    def error(self) -> BaseException | None:
        """The exception a callback raised (e.g. a full disk), if any."""
        return self._error

    def counts(self) -> dict[str, int]:
        return {name: t.received for name, t in self.topics.items()}

    def close(self) -> dict:
        """Stop subscribing and finalize the bag; return its metadata. Idempotent."""
        with self._lock:
            if self._closed:
                return self.writer.metadata()
            self._closed = True
        # the bag first: an orphaned recorder has RECORDER_STOP_GRACE_S before its SIGKILL, and
        # tearing down the subscriptions talks to DDS and need not come before the metadata (a
        # SIGKILLed orchestrator's bag was once left without metadata.yaml, under load)
        meta = self.writer.close()
        for timer in (self._discovery_timer, self._flush_timer):
            try:
                self.node.destroy_timer(timer)
            except Exception:  # noqa: BLE001 - node already destroyed
                pass
        for t in self.topics.values():
            if t.subscription is not None:
                try:
                    self.node.destroy_subscription(t.subscription)
                except Exception:  # noqa: BLE001
                    pass
                t.subscription = None
        self.log(f"record: wrote {meta['message_count']} message(s) on "
                 f"{len(meta['topics_with_message_count'])} topic(s) to {self.options.output}")
        return meta


def take_until_quiet(take: Callable[[], int], *, quiet: float = SETTLE_QUIET_S,
                     limit: float = SETTLE_LIMIT_S, clock: Callable[[], float] = time.monotonic,
                     sleep: Callable[[float], None] = time.sleep, poll: float = 0.005) -> int:
    """Call ``take`` (returns how many messages it wrote) until it has written nothing for
    ``quiet`` wall seconds, at most ``limit`` seconds in all; return the total written."""
    start = last_arrival = clock()
    total = 0
    while True:
        taken = take()
        now = clock()
        if taken:
            total += taken
            last_arrival = now
        if now - last_arrival >= quiet or now - start >= limit:
            return total
        sleep(poll)


def _spin_and_count(executor, recorder: BagRecorder) -> int:
    before = sum(recorder.counts().values())
    executor.spin_once(timeout_sec=0.0)
    return sum(recorder.counts().values()) - before


def _take_queued(topic: _Topic) -> list:
    """Every (bytes, message info) already queued on ``topic``'s subscription."""
    sub = topic.subscription
    if sub is None:
        return []
    taken_all = []
    handle = sub.handle
    with handle:  # holds the handle alive; its __enter__ returns nothing
        while True:
            taken = handle.take_message(sub.msg_type, True)
            if taken is None:
                return taken_all
            taken_all.append(taken)


def run_recorder(options: RecorderOptions, stop: threading.Event | None = None, *,
                 log: Callable[[str], None] = _stderr, install_signal_handlers: bool = True,
                 ros_args: list[str] | None = None) -> dict:
    """Record in this process until ``stop`` is set, SIGINT/SIGTERM or ``options.duration``.

    Owns its own rclpy context. Returns the bag metadata. Raises BagError for bag problems.
    """

    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from rclpy.signals import SignalHandlerOptions

    from ballbot_msgs_py.lifeline import watch_parent

    stop = stop or threading.Event()
    previous = install_stop_handlers(stop, install_signal_handlers)
    # Started by the orchestrator: its death (even a SIGKILL) is a clean stop that finalizes the
    # bag; the process group is SIGKILLed only if finalizing takes longer than the grace.
    watch_parent(grace=RECORDER_STOP_GRACE_S, on_orphaned=stop.set)
    context = rclpy.Context()
    rclpy.init(args=["bag_recorder"] + list(ros_args or []), context=context,
               signal_handler_options=SignalHandlerOptions.NO)
    recorder = None
    node = None
    executor = None
    polled = False
    try:
        overrides = [Parameter("use_sim_time", value=True)] if options.use_sim_time else []
        node = rclpy.create_node(f"ballbot_bag_recorder_{os.getpid()}", context=context,
                                 enable_rosout=False, start_parameter_services=False,
                                 parameter_overrides=overrides)
        recorder = BagRecorder(node, options, log=log)
        deadline = None if options.duration is None else time.monotonic() + options.duration
        # sim time needs the executor, for the /clock subscription behind node.get_clock()
        polled = not options.use_sim_time
        if not polled:
            executor = SingleThreadedExecutor(context=context)
            executor.add_node(node)
        next_discovery = next_flush = time.monotonic()
        while not stop.is_set():
            now = time.monotonic()
            if deadline is not None and now >= deadline:
                break
            if not polled:
                executor.spin_once(timeout_sec=0.1)
            else:
                recorder.drain_all()
                if now >= next_discovery:
                    recorder.discover()
                    next_discovery = now + options.poll_interval
                if now >= next_flush:
                    recorder.poll_writer()
                    next_flush = now + max(0.05, options.flush_interval / 2)
                stop.wait(options.take_interval)
            if recorder.error is not None:
                exc = recorder.error
                reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else exc
                raise BagError(f"recording failed: {reason}")
    except KeyboardInterrupt:
        pass
    finally:
        if recorder is not None and recorder.error is None:
            try:
                take_until_quiet(recorder.drain_all if polled
                                 else lambda: _spin_and_count(executor, recorder))
            except Exception:  # noqa: BLE001 - e.g. the context already shut down: close anyway
                pass
        meta = recorder.close() if recorder is not None else None
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown(context=context)
        restore_handlers(previous)
    return meta
