"""The Foxglove bridge's pure decisions: which topics to serve, when to hold a subscription,
with which QoS, and where to listen."""

from __future__ import annotations

import pytest

from ballbot_msgs_py.bag import offered_qos
from ballbot_msgs_py.bridge import policy
from ballbot_msgs_py.errors import ConfigError


def test_plan_advertises_published_single_type_topics_and_withdraws_departed_ones():
    graph = [("/a", ["std_msgs/msg/String"]), ("/b", ["nav_msgs/msg/Path"]),
             ("/two", ["std_msgs/msg/String", "std_msgs/msg/Int32"]),
             ("/silent", ["std_msgs/msg/String"]), ("/odd", ["weird_msgs/msg/X"])]
    pubs = {"/a": 1, "/b": 2, "/two": 1, "/silent": 0, "/odd": 1}
    plan = policy.plan_channels(graph, pubs, {}, known_type=lambda t: not t.startswith("weird"))
    assert plan.advertise == {"/a": "std_msgs/msg/String", "/b": "nav_msgs/msg/Path"}
    assert plan.withdraw == ()
    # next poll: /a lost its publisher but is still on the graph (kept: a restarting publisher
    # keeps its viewers), /b unchanged, /c is new, /gone left the graph
    served = {"/a": "std_msgs/msg/String", "/b": "nav_msgs/msg/Path", "/gone": "x/msg/Y"}
    graph = [("/a", ["std_msgs/msg/String"]), ("/b", ["nav_msgs/msg/Path"]),
             ("/c", ["std_msgs/msg/String"])]
    plan = policy.plan_channels(graph, {"/a": 0, "/b": 1, "/c": 1}, served)
    assert plan.advertise == {"/c": "std_msgs/msg/String"}
    assert plan.withdraw == ("/gone",)


def test_plan_readvertises_a_topic_whose_type_changed():
    plan = policy.plan_channels([("/a", ["std_msgs/msg/Int32"])], {"/a": 1},
                                {"/a": "std_msgs/msg/String"})
    assert plan.withdraw == ("/a",) and plan.advertise == {"/a": "std_msgs/msg/Int32"}


def test_subscription_held_from_the_first_client_to_the_last():
    counts = policy.SubscriberCounts()
    assert counts.subscribe(7, client_id=1) is True        # first: subscribe in ROS
    assert counts.subscribe(7, client_id=2) is False
    assert counts.subscribe(7, client_id=2) is False       # a repeat changes nothing
    assert counts.count(7) == 2
    assert counts.unsubscribe(7, client_id=1) is False
    assert counts.unsubscribe(7, client_id=3) is False     # never subscribed
    assert counts.unsubscribe(7, client_id=2) is True      # last: drop the ROS subscription
    assert counts.unsubscribe(7, client_id=2) is False
    counts.subscribe(8, 1)
    counts.forget(8)
    assert counts.count(8) == 0 and counts.subscribe(8, 1) is True


def _offer(**kw):
    return dict(offered_qos.default_profile(), **kw)


def test_volatile_topics_best_effort_latched_topics_reliable_transient_local():
    assert policy.bridge_qos([_offer(), _offer(reliability="best_effort")]) == {
        "reliability": "best_effort", "durability": "volatile", "depth": policy.VOLATILE_DEPTH}
    latched = [_offer(durability="transient_local", depth=1),
               _offer(durability="transient_local", depth=5)]
    assert policy.bridge_qos(latched) == {"reliability": "reliable",
                                          "durability": "transient_local", "depth": 5}
    # one volatile publisher among latched ones: a transient-local reader would not match it
    assert policy.bridge_qos(latched + [_offer()])["durability"] == "volatile"
    assert policy.bridge_qos([])["durability"] == "volatile"


def test_loopback_is_quiet_anything_wider_warns():
    for host in ("127.0.0.1", "localhost", "::1", "127.0.0.5"):
        assert policy.check_host(host) is None
    for host in ("0.0.0.0", "192.168.1.10", "::", "robot.example"):
        assert "RELIABILITY.md" in policy.check_host(host)
    with pytest.raises(ConfigError):
        policy.check_host(" ")
    assert policy.check_port(8765) == 8765
    for bad in (-1, 65536, True, "8765"):
        with pytest.raises(ConfigError):
            policy.check_port(bad)
