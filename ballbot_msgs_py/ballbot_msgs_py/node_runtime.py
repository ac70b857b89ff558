"""The common ``main()`` of every ballbot node: CLI, strict parameters, spin, clean shutdown.

Each node module calls :func:`run_node` with its name, a description, its config dataclass and a
factory. The command line is::

    python -m PACKAGE.NODE [--params-file F ...] [-p name:=value ...] [--ros-args ...]

``--help`` works without a ROS graph; a bad parameter prints one line and exits 2.
"""

from __future__ import annotations

import argparse
import gc
import os
import signal
import sys
import threading
from collections.abc import Callable, Sequence
from typing import Any

from ballbot_msgs_py.config import from_mapping
from ballbot_msgs_py.errors import BallbotError
from ballbot_msgs_py.params import apply_overrides, load_parameter_files

EXIT_CONFIG = 2
#: Wall seconds an orphaned node gets to stop cleanly before its process group is SIGKILLed.
NODE_STOP_GRACE_S = 1.0


def _namespace_from_ros_args(ros_args: Sequence[str]) -> str:
    for i, arg in enumerate(ros_args):
        if arg.startswith("__ns:="):
            return arg.split(":=", 1)[1]
        if arg in ("-r", "--remap") and i + 1 < len(ros_args) and ros_args[i + 1].startswith("__ns:="):
            return ros_args[i + 1].split(":=", 1)[1]
    return "/"


def parse_node_cli(node_name: str, description: str, config_cls: type,
                   argv: Sequence[str] | None = None) -> tuple[Any, list[str]]:
    """Parse the node command line; return (validated config, arguments for rclpy.init)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    ros_args: list[str] = []
    if "--ros-args" in argv:
        i = argv.index("--ros-args")
        argv, ros_args = argv[:i], argv[i:]
    parser = argparse.ArgumentParser(
        prog=f"{node_name}", description=description,
        epilog="Parameters: see config/*.yaml and the README. Unknown keys are errors.")
    parser.add_argument("--params-file", action="append", default=[], metavar="FILE",
                        help="YAML in 'node_name: ros__parameters:' form (repeatable)")
    parser.add_argument("-p", "--param", action="append", default=[], metavar="NAME:=VALUE",
                        help="override one parameter (repeatable)")
    args = parser.parse_args(argv)
    namespace = _namespace_from_ros_args(ros_args)
    values = load_parameter_files(args.params_file, node_name, namespace)
    apply_overrides(values, args.param)
    config = from_mapping(config_cls, values, node_name)
    return config, ros_args


def run_node(node_name: str, description: str, config_cls: type,
             make_node: Callable[[Any, list[str]], Any], argv: Sequence[str] | None = None) -> int:
    """Parse the CLI, build the node with ``make_node(config, ros_args)`` and spin it.

    Returns the process exit code: 0 on a clean stop (SIGINT, SIGTERM), 2 on bad configuration.
    Started by the orchestrator, the node stops when the orchestrator dies, however it died
    (:func:`ballbot_msgs_py.lifeline.watch_parent`: SIGTERM, then SIGKILL of its process group,
    compilers included, one second later).
    """
    from ballbot_msgs_py.lifeline import watch_parent

    watch_parent(grace=NODE_STOP_GRACE_S)
    try:
        config, ros_args = parse_node_cli(node_name, description, config_cls, argv)
    except BallbotError as exc:
        print(f"{node_name}: error: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    import rclpy
    from rclpy.executors import ExternalShutdownException

    rclpy.init(args=["ballbot"] + ros_args)
    node = None
    try:
        node = make_node(config, ros_args)
        # everything built so far (CasADi functions, messages, the model) lives for the whole
        # run: move it out of the collector's generations, so a full collection stays short
        gc.collect()
        gc.freeze()
        executor = make_executor()
        executor.add_node(node)
        spin_until_shutdown(executor)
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


def spin_until_shutdown(executor, period: float = 0.1) -> None:
    """Dispatch callbacks until the context shuts down (SIGINT/SIGTERM or a node's own stop).

    ``spin_once`` with a timeout instead of ``spin()``: rclpy 7.1.6's ``EventsExecutor.spin()``
    never dispatched here (a node's timers and subscriptions stayed silent), ``spin_once`` does.
    """
    import rclpy

    context = executor.context
    while rclpy.ok(context=context):
        executor.spin_once(timeout_sec=period)


def install_stop_handlers(stop: threading.Event, install: bool = True) -> dict:
    """Make SIGINT and SIGTERM set ``stop`` (main thread only); return the previous handlers.

    For tools that finalize files on Ctrl-C (recorder, player): pass the result to
    :func:`restore_handlers` once done.
    """
    previous = {}
    if install and threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, lambda *_: stop.set())
    return previous


def restore_handlers(previous: dict) -> None:
    """Put back the signal handlers that :func:`install_stop_handlers` replaced."""
    for sig, handler in previous.items():
        signal.signal(sig, handler)
