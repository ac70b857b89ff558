"""Each small thing has one home: stamp <-> nanoseconds, the seconds constant, state dimensions.

The stamp functions are checked against real ``builtin_interfaces/Time`` messages, and the
"one home" rules against the packages' source (``ast``), so a second copy fails the suite.
"""

from __future__ import annotations

import ast
import re
from types import SimpleNamespace

import pytest
from builtin_interfaces.msg import Time
from rclpy.serialization import deserialize_message, serialize_message

from ballbot_msgs_py import stamps
from ballbot_msgs_py.errors import MessageError
from tests import import_graph as ig


@pytest.mark.parametrize("ns", [0, 1, 999_999_999, 1_000_000_000, 1_234_567_890_123,
                                stamps.MAX_STAMP_NS])
def test_split_and_join_round_trip_through_a_serialized_time(ns):
    msg = Time()
    stamps.set_stamp(msg, ns)
    wire = deserialize_message(serialize_message(msg), Time)
    assert stamps.stamp_to_ns(wire) == stamps.to_ns(wire) == ns
    assert (wire.sec, wire.nanosec) == (ns // 10**9, ns % 10**9)


def test_out_of_range_and_malformed_stamps_are_refused():
    for ns in (-1, stamps.MAX_STAMP_NS + 1):
        with pytest.raises(MessageError, match="out of range"):
            stamps.split_ns(ns)
    with pytest.raises(MessageError, match="negative"):
        stamps.stamp_to_ns(SimpleNamespace(sec=-1, nanosec=0))
    with pytest.raises(MessageError, match="nanosec"):
        stamps.stamp_to_ns(SimpleNamespace(sec=0, nanosec=10**9))
    # unchecked conversion of a decoded (duck-typed) stamp, e.g. from mcap_ros2
    assert stamps.to_ns(SimpleNamespace(sec=2, nanosec=5)) == 2_000_000_005
    assert stamps.seconds_to_ns(0.02) == 20_000_000 and stamps.seconds_to_ns(1e-10) == 0


def _package_sources():
    for name, (path, source) in ig.source_modules().items():
        yield name, path, source


def test_stamp_arithmetic_lives_only_in_stamps():
    # `x.sec * 1_000_000_000 + x.nanosec` and `divmod(ns, 1_000_000_000)` belong to stamps.py
    pattern = re.compile(r"\.sec\s*\*|divmod\([^()]*,\s*(1_000_000_000|10\s*\*\*\s*9)\s*\)")
    found = [f"{path.relative_to(ig.REPO)}:{i}: {line.strip()}"
             for name, path, source in _package_sources() if name != "ballbot_msgs_py.stamps"
             for i, line in enumerate(source.splitlines(), 1) if pattern.search(line)]
    assert not found, "\n".join(found)


def _assigned_constants(source: str) -> dict[str, object]:
    out = {}
    for node in ast.parse(source).body:
        if isinstance(node, ast.Assign) and isinstance(node.value, ast.Constant):
            for target in node.targets:
                if isinstance(target, ast.Name):
                    out[target.id] = node.value.value
    return out


def test_state_dimensions_and_the_second_are_defined_once():
    homes = {"N_X": "ballbot_sim.dynamics", "N_U": "ballbot_sim.dynamics",
             "N_Q": "ballbot_sim.dynamics"}
    seconds = []
    for name, path, source in _package_sources():
        constants = _assigned_constants(source)
        for const, home in homes.items():
            assert const not in constants or name == home, f"{name} defines {const} again"
        seconds += [f"{name}.{k}" for k, v in constants.items()
                    if v == 1_000_000_000 and re.fullmatch(r"_?NS(_PER_S(EC)?)?", k)]
    assert seconds == ["ballbot_msgs_py.stamps.NS_PER_S"], seconds
    from ballbot_sim import dynamics
    assert (dynamics.N_Q, dynamics.N_X, dynamics.N_U) == (5, 10, 3)


def test_the_checks_see_a_second_copy():
    assert re.search(r"\.sec\s*\*", "t = msg.header.stamp.sec * NS + msg.header.stamp.nanosec")
    assert re.search(r"divmod\([^()]*,\s*(1_000_000_000|10\s*\*\*\s*9)\s*\)", "divmod(t_ns, 1_000_000_000)")
    assert _assigned_constants("N_X = 10\nNS = 1_000_000_000\n") == {"N_X": 10, "NS": 1_000_000_000}
