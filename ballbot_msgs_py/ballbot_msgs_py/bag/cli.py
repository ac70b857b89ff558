"""Command lines of the bag tools: ``ballbot bag record | play | info | reindex`` (the first
three also as ``ballbot record`` etc.).

Each ``*_main(argv) -> int`` parses its arguments (``--help`` needs no ROS graph), prints problems
as one ``<command>: error: ...`` line on stderr and returns the exit code, never a traceback for a
user error:

- 0: done (record also after Ctrl-C/SIGTERM, which finalize the bag; play after Ctrl-C);
- 1: ``info`` on a damaged bag or one without metadata.yaml (the readable part is printed,
  then one line saying to run ``ballbot bag reindex BAG``); any bag or file-system error of
  record or play (play refuses such a bag unless ``--partial``);
- 2: bad arguments (argparse), or ``info`` on something with nothing readable (empty file,
  random bytes, a directory without a bag).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Sequence

from ballbot_msgs_py.errors import BagError

EXIT_OK = 0
EXIT_DAMAGED = 1
EXIT_UNUSABLE = 2


def _error(prog: str, message: object) -> None:
    text = " ".join(str(message).split("\n")).strip()
    print(f"{prog}: error: {text}", file=sys.stderr, flush=True)


def _split_ros_args(argv: Sequence[str]) -> tuple[list[str], list[str]]:
    argv = list(argv)
    if "--ros-args" in argv:
        i = argv.index("--ros-args")
        return argv[:i], argv[i:]
    return argv, []


def _positive(text: str) -> float:
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {text}")
    return value


def _non_negative(text: str) -> float:
    value = float(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must not be negative, got {text}")
    return value


def _size(text: str) -> int:
    t = text.strip().lower()
    scale = 1
    for suffix, factor in (("kib", 1024), ("k", 1024), ("mib", 1 << 20), ("m", 1 << 20)):
        if t.endswith(suffix):
            t, scale = t[: -len(suffix)], factor
            break
    try:
        value = int(float(t) * scale)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a size: {text}") from None
    if value < 1024:
        raise argparse.ArgumentTypeError(f"must be at least 1 KiB, got {text}")
    return value


# ---------------------------------------------------------------------------------------------
# record
# ---------------------------------------------------------------------------------------------
def record_parser(prog: str = "record") -> argparse.ArgumentParser:
    from ballbot_msgs_py.bag.writer import DEFAULT_CHUNK_SIZE, DEFAULT_FLUSH_INTERVAL

    p = argparse.ArgumentParser(
        prog=prog, description="Record topics into a rosbag2 (Jazzy) MCAP bag directory.",
        epilog="Ctrl-C or SIGTERM finalizes the bag (exit 0). The bag is written in chunks as it "
               f"goes (a chunk is flushed at {DEFAULT_CHUNK_SIZE // 1024} KiB or "
               f"{DEFAULT_FLUSH_INTERVAL:g} s), so after a SIGKILL everything up to the last "
               "flushed chunk is still readable. Arguments after --ros-args go to rclpy.")
    p.add_argument("-o", "--output", required=True, metavar="DIR",
                   help="bag directory to create (must not exist, or be empty)")
    sel = p.add_mutually_exclusive_group(required=True)
    sel.add_argument("--topics", nargs="+", metavar="T", help="topics to record")
    sel.add_argument("-a", "--all", action="store_true", help="record every topic (discovered "
                     "while running; hidden topics only with --include-hidden-topics)")
    p.add_argument("--exclude", metavar="REGEX", help="with --all: skip topics matching REGEX")
    p.add_argument("--include-hidden-topics", action="store_true")
    p.add_argument("--duration", type=_positive, metavar="S",
                   help="stop and finalize after S seconds (default: until Ctrl-C/SIGTERM)")
    p.add_argument("--use-sim-time", action="store_true",
                   help="log times from /clock (recording starts once /clock is seen)")
    p.add_argument("--chunk-size", type=_size, default=DEFAULT_CHUNK_SIZE, metavar="BYTES",
                   help="flush a chunk when it holds this much (default 256KiB; accepts K/M)")
    p.add_argument("--flush-interval", type=_positive, default=DEFAULT_FLUSH_INTERVAL,
                   metavar="S", help="flush a chunk at the latest S seconds after its first "
                                     "message (default %(default)s)")
    p.add_argument("--compression", choices=["none", "zstd", "lz4"], default="none",
                   help="chunk compression (default none, as rosbag2)")
    p.add_argument("--poll-interval", type=_positive, default=0.5, metavar="S",
                   help="how often to look for new topics (default %(default)s s)")
    p.add_argument("--depth", type=int, default=1000,
                   help="subscription queue depth (default %(default)s)")
    return p


def record_main(argv: Sequence[str] | None = None, prog: str = "record") -> int:
    argv, ros_args = _split_ros_args(sys.argv[1:] if argv is None else argv)
    args = record_parser(prog).parse_args(argv)
    from ballbot_msgs_py.bag.recorder import RecorderOptions, run_recorder

    options = RecorderOptions(
        output=Path(args.output), topics=list(args.topics or []), all_topics=args.all,
        include_hidden=args.include_hidden_topics, exclude=args.exclude,
        use_sim_time=args.use_sim_time, duration=args.duration, chunk_size=args.chunk_size,
        flush_interval=args.flush_interval,
        compression=None if args.compression == "none" else args.compression,
        poll_interval=args.poll_interval, depth=args.depth)
    if args.exclude:
        import re
        try:
            re.compile(args.exclude)
        except re.error as exc:
            _error(prog, f"--exclude: invalid regular expression: {exc}")
            return EXIT_UNUSABLE
    try:
        run_recorder(options, log=lambda line: print(line, file=sys.stderr, flush=True),
                     ros_args=ros_args)
    except BagError as exc:
        _error(prog, exc)
        return EXIT_DAMAGED
    except OSError as exc:
        _error(prog, f"{exc.filename or args.output}: {exc.strerror or exc}")
        return EXIT_DAMAGED
    except KeyboardInterrupt:  # a second Ctrl-C while finalizing
        _error(prog, "interrupted while finalizing the bag")
        return EXIT_DAMAGED
    return EXIT_OK


# ---------------------------------------------------------------------------------------------
# play
# ---------------------------------------------------------------------------------------------
def play_parser(prog: str = "play") -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=prog, description="Replay a bag (directory or lone .mcap) in log-time order.",
        epilog="Topics whose message type is not installed are skipped with a warning. "
               "Arguments after --ros-args go to rclpy.")
    p.add_argument("bag", metavar="BAG", help="bag directory or .mcap file")
    p.add_argument("-r", "--rate", type=_positive, default=1.0, help="speed factor (default 1)")
    p.add_argument("-l", "--loop", action="store_true", help="start again at the end")
    p.add_argument("--topics", nargs="+", metavar="T", help="play only these topics")
    p.add_argument("--clock", action="store_true",
                   help="publish /clock from the bag's times (for use_sim_time nodes)")
    p.add_argument("--clock-rate", type=_positive, default=100.0, metavar="HZ",
                   help="/clock publishing rate with --clock (default %(default)s)")
    p.add_argument("--start-offset", type=_non_negative, default=0.0, metavar="S",
                   help="skip the first S seconds of the bag")
    p.add_argument("--delay", type=_non_negative, default=0.0, metavar="S",
                   help="wait S seconds after creating the publishers")
    p.add_argument("--wait-for-subscribers", type=_non_negative, nargs="?", const=10.0,
                   default=0.0, metavar="TIMEOUT",
                   help="before playing, wait (up to TIMEOUT s, default 10) until every "
                        "topic with messages to play has a subscriber")
    p.add_argument("--depth", type=int, default=1000,
                   help="publisher queue depth (default %(default)s)")
    p.add_argument("--partial", action="store_true",
                   help="play the readable part of a damaged (e.g. truncated) bag")
    return p


def play_main(argv: Sequence[str] | None = None, prog: str = "play") -> int:
    argv, ros_args = _split_ros_args(sys.argv[1:] if argv is None else argv)
    args = play_parser(prog).parse_args(argv)
    from ballbot_msgs_py.bag.player import PlayerOptions, run_player

    options = PlayerOptions(rate=args.rate, loop=args.loop, topics=args.topics,
                            clock=args.clock, clock_rate=args.clock_rate,
                            start_offset=args.start_offset, depth=args.depth,
                            wait_for_subscribers=args.wait_for_subscribers, delay=args.delay,
                            partial=args.partial)
    log = (lambda line: print(line, file=sys.stderr, flush=True))
    try:
        stats = run_player(args.bag, options, log=log, ros_args=ros_args)
    except BagError as exc:
        _error(prog, exc)
        return EXIT_DAMAGED
    except OSError as exc:
        _error(prog, f"{exc.filename or args.bag}: {exc.strerror or exc}")
        return EXIT_DAMAGED
    except KeyboardInterrupt:
        return EXIT_OK
    skipped = f", skipped {len(stats.skipped)} topic(s)" if stats.skipped else ""
    log(f"play: published {stats.total} message(s) on {len(stats.published)} topic(s)"
        f"{skipped}" + (" (interrupted)" if stats.interrupted else ""))
    return EXIT_OK


# ---------------------------------------------------------------------------------------------
# info
# ---------------------------------------------------------------------------------------------
def info_parser(prog: str = "info") -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=prog, description="Print a bag's topics, types, counts and times "
                               "(like `ros2 bag info`).",
        epilog="Exit status: 0 intact, 1 damaged (the readable part is shown), 2 not a bag.")
    p.add_argument("bag", metavar="BAG", help="bag directory or .mcap file")
    p.add_argument("--verify", action="store_true",
                   help="read every chunk (checks CRCs) instead of trusting the summary")
    return p


def info_main(argv: Sequence[str] | None = None, prog: str = "info") -> int:
    args = info_parser(prog).parse_args(list(sys.argv[1:] if argv is None else argv))
    from ballbot_msgs_py.bag.reader import BagReader, format_info

    try:
        reader = BagReader(args.bag, verify=args.verify)
    except BagError as exc:
        _error(prog, exc)
        return EXIT_UNUSABLE
    except OSError as exc:
        _error(prog, f"{exc.filename or args.bag}: {exc.strerror or exc}")
        return EXIT_UNUSABLE
    info = reader.info
    print(format_info(info), flush=True)
    if info.needs_reindex:
        from ballbot_msgs_py.bag.reader import reindex_hint
        _error(prog, reindex_hint(info))
        return EXIT_DAMAGED
    return EXIT_OK


# ---------------------------------------------------------------------------------------------
# reindex
# ---------------------------------------------------------------------------------------------
def reindex_parser(prog: str = "reindex") -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=prog, description="Rebuild metadata.yaml and the MCAP summary (chunk indexes, "
        "statistics) of a bag whose recording did not finish (a killed recorder), from what is "
        "on disk, like `ros2 bag reindex`.",
        epilog="Every complete chunk is kept; a record cut off by the kill, or a corrupt chunk, "
               "is dropped. Files that are already finished are left as they are. Exit status: "
               "0 done, 2 nothing readable.")
    p.add_argument("bag", metavar="BAG", help="bag directory (or a lone .mcap file)")
    return p


def reindex_main(argv: Sequence[str] | None = None, prog: str = "reindex") -> int:
    args = reindex_parser(prog).parse_args(list(sys.argv[1:] if argv is None else argv))
    from ballbot_msgs_py.bag.reindex import reindex

    try:
        result = reindex(args.bag)
    except BagError as exc:
        _error(prog, exc)
        return EXIT_UNUSABLE
    except OSError as exc:
        _error(prog, f"{exc.filename or args.bag}: {exc.strerror or exc}")
        return EXIT_UNUSABLE
    done = (f"rewrote {', '.join(p.name for p in result.rewritten)}" if result.rewritten
            else "every file already had its summary")
    meta = "; wrote metadata.yaml" if result.metadata_written else ""
    print(f"reindex: {result.messages} message(s) in {len(result.files)} file(s): {done}{meta}",
          file=sys.stderr, flush=True)
    for problem in result.dropped:
        print(f"reindex: note: {problem}", file=sys.stderr, flush=True)
    return EXIT_OK


# ---------------------------------------------------------------------------------------------
# dispatch (``orchestrate.py record|play|info ...`` calls ``main([command, *args])``)
# ---------------------------------------------------------------------------------------------
COMMANDS = {"record": record_main, "play": play_main, "info": info_main,
            "reindex": reindex_main}


def bag_main(argv: Sequence[str] | None = None, prog: str = "bag") -> int:
    """``ballbot bag record|play|info|reindex ...`` -> exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in ("-h", "--help"):
        print(f"usage: {prog} {{{','.join(COMMANDS)}}} ...\n\n"
              f"Run '{prog} COMMAND --help' for the arguments of a command.")
        return EXIT_OK
    if not argv or argv[0] not in COMMANDS:
        got = f"unknown command {argv[0]!r}; " if argv else ""
        _error(prog, f"{got}expected one of: {', '.join(COMMANDS)}")
        return EXIT_UNUSABLE
    name, rest = argv[0], argv[1:]
    try:
        return COMMANDS[name](rest, prog=f"{prog} {name}")
    except KeyboardInterrupt:
        return EXIT_OK


def main(argv: Sequence[str] | None = None) -> int:
    """``main(["info", "BAG"])`` -> exit code. The first item names the command."""
    return bag_main(argv, prog="orchestrate.py")


if __name__ == "__main__":
    sys.exit(main())
