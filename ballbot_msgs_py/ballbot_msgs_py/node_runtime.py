"""The common ``main()`` of every ballbot node: ROS arguments, strict parameters, spin, stop.

Each node module calls :func:`run_node` with its name, a description, its config dataclass, its
default files and a factory. The command line is the standard one of a ROS 2 node::

    sim_node [--ros-args [--params-file FILE] [-p name:=value] [-r __ns:=/robot1] ...]

The node loads its installed defaults itself (:mod:`ballbot_msgs_py.resources`), then applies
what ``--ros-args`` gives (:mod:`ballbot_msgs_py.ros_params`). ``--help`` works without a ROS
graph and lists every parameter; a bad parameter prints one line and exits 2.
"""

from __future__ import annotations

import gc
import os
import signal
import sys
import threading
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from ballbot_msgs_py.errors import BallbotError, ConfigError
from ballbot_msgs_py.param_specs import help_text
from ballbot_msgs_py.params import file_sections
from ballbot_msgs_py.ros_params import check_files_exist, declare, init_rclpy, probe, resolve

EXIT_CONFIG = 2
#: Wall seconds an orphaned node gets to stop cleanly before its process group is SIGKILLed.
NODE_STOP_GRACE_S = 1.0


def split_argv(argv: Sequence[str]) -> tuple[list[str], list[str]]:
    """(arguments before the first ``--ros-args``, the rest)."""
    argv = list(argv)
    if "--ros-args" in argv:
        i = argv.index("--ros-args")
        return argv[:i], argv[i:]
    return argv, []


def default_values(node_name: str, default_files: Sequence[Path]) -> dict[str, Any]:
    """The installed defaults of a node in the root namespace, for ``--help``."""
    values: dict[str, Any] = {}
    for path in default_files:
        named, wildcard = file_sections(path, "/" + node_name)
        values.update(wildcard)
        values.update(named)
    return values


def run_node(node_name: str, description: str, config_cls: type,
             make_node: Callable[[Any, list[str]], Any], argv: Sequence[str] | None = None,
             default_files: Sequence[Path] | Callable[[], Sequence[Path]] = (),
             scenario_values: Callable[[str], Mapping[str, Any]] | None = None) -> int:
    """Configure from ROS arguments, build the node with ``make_node(config, ros_args)``, spin.

    Parameters
    ----------
    default_files : paths, or a callable giving them
        The installed defaults (model.yaml, <node>.yaml), loaded before ``--ros-args``.
    scenario_values : callable, optional
        For nodes with a ``scenario_file`` parameter: the parameter values a scenario implies.

    Returns the process exit code: 0 on a clean stop (SIGINT, SIGTERM), 2 on bad configuration.
    Started by the orchestrator, the node stops when the orchestrator dies, however it died
    (:func:`ballbot_msgs_py.lifeline.watch_parent`: SIGTERM, then SIGKILL of its process group,
    compilers included, one second later).
    """
    from ballbot_msgs_py.lifeline import watch_parent

    watch_parent(grace=NODE_STOP_GRACE_S)
    own, ros_args = split_argv(sys.argv[1:] if argv is None else argv)
    try:
        files = list(default_files() if callable(default_files) else default_files)
        if own and own[0] in ("-h", "--help"):
            print(help_text(node_name, description, config_cls,
                            default_values(node_name, files)))
            return 0
        if own:
            raise ConfigError(f"unexpected argument {own[0]!r}: a node takes only "
                              "--ros-args (--params-file FILE, -p NAME:=VALUE, -r __ns:=/NS)")
        check_files_exist(ros_args)
        init_rclpy(node_name, ros_args, own_signal_handlers=True)
    except BallbotError as exc:
        print(f"{node_name}: error: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    import rclpy
    from rclpy.executors import ExternalShutdownException

    node = None
    stop = threading.Event()
    previous = install_stop_handlers(stop, second_interrupts=True)
    try:
        fqn, overrides, reserved = probe(node_name)
        config, values = resolve(config_cls, fqn, files, ros_args, overrides, reserved,
                                 scenario_values)
        node = make_node(config, ros_args)
        declare(node, config_cls, values)
        # everything built so far (CasADi functions, messages, the model) lives for the whole
        # run: move it out of the collector's generations, so a full collection stays short
        gc.collect()
        gc.freeze()
        executor = make_executor()
        executor.add_node(node)
        spin_until_shutdown(executor, stop=stop)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except BallbotError as exc:
        print(f"{node_name}: error: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    finally:
        if node is not None:
            close = getattr(node, "close", None)
            if callable(close):
                close()
            node.destroy_node()
        rclpy.try_shutdown()
        restore_handlers(previous)
    return 0


def make_executor():
    """The EventsExecutor by default; ``BALLBOT_EXECUTOR=single`` selects the SingleThreadedExecutor.

    Measured on this 2-core machine (``make bench``, closed loop): the EventsExecutor costs a
    fraction of the single-threaded one per message (no wait set rebuilt for every callback),
    which is what lets the graph run in real time. Its ``spin()`` busy-waits without dispatching
    in rclpy 7.1.6, so :func:`spin_until_shutdown` drives it with ``spin_once``.
    """
    choice = os.environ.get("BALLBOT_EXECUTOR", "events")
    if choice == "events":
        from rclpy.experimental import EventsExecutor
        return EventsExecutor()
    from rclpy.executors import SingleThreadedExecutor
    return SingleThreadedExecutor()


def spin_until_shutdown(executor, period: float = 0.1, stop: threading.Event | None = None
                        ) -> None:
    """Dispatch callbacks until ``stop`` is set (SIGINT/SIGTERM) or the context shuts down.

    A stop asked for by a signal takes effect between callbacks: the one in progress (an NMPC
    solve, a bag write) finishes and its messages go out while the context is still valid.

    ``spin_once`` with a timeout instead of ``spin()``: rclpy 7.1.6's ``EventsExecutor.spin()``
    never dispatched here (a node's timers and subscriptions stayed silent), ``spin_once`` does.
    """
    import rclpy

    context = executor.context
    while rclpy.ok(context=context) and not (stop is not None and stop.is_set()):
        executor.spin_once(timeout_sec=period)


def install_stop_handlers(stop: threading.Event, install: bool = True,
                          second_interrupts: bool = False) -> dict:
    """Make SIGINT and SIGTERM set ``stop`` (main thread only); return the previous handlers.

    For tools that finalize files on Ctrl-C (recorder, player) and for the nodes: pass the result
    to :func:`restore_handlers` once done. With ``second_interrupts``, a signal arriving after
    ``stop`` is set raises KeyboardInterrupt, so a second Ctrl-C ends a long callback (a compile).
    """
    def on_signal(*_):
        if second_interrupts and stop.is_set():
            raise KeyboardInterrupt
        stop.set()

    previous = {}
    if install and threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, on_signal)
    return previous


def restore_handlers(previous: dict) -> None:
    """Put back the signal handlers that :func:`install_stop_handlers` replaced."""
    for sig, handler in previous.items():
        signal.signal(sig, handler)
