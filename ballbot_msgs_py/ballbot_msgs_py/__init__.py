"""The interface contract of the ballbot graph, and the tools built on it.

Top-level modules are the contract: topic names, QoS, message conversions, the obstacle-marker
convention, validated configs, strict parameter files, the scenario schema, the node runtime and
the compiled-function cache. Subpackages sit above every node: :mod:`~ballbot_msgs_py.bag`
(MCAP recorder, player, reader), :mod:`~ballbot_msgs_py.orchestrator` (the ``ballbot`` command)
and :mod:`~ballbot_msgs_py.analysis` (metrics and figures from a bag).

Modules that touch rclpy or message classes are imported explicitly by nodes; importing this
package itself pulls in nothing heavy.
"""
