"""The arrays of one run, read from a bag alone (``orchestrate.py report``).

Decodes with ``mcap`` + ``mcap_ros2.decoder`` (no ROS graph needed). A bag of
``orchestrate.py run --bag`` is self-contained: the scenario text is on ``/ballbot/scenario`` and
each robot's reference on its ``ballbot/plan``.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import yaml

from ballbot_msgs_py import topics
from ballbot_msgs_py.errors import BagError, BallbotError
from ballbot_msgs_py.stamps import to_ns

SCENARIO_TOPIC = "/ballbot/scenario"


def mcap_files(path: str | Path) -> list[Path]:
    """The .mcap files of a bag directory (sorted), or the lone file itself."""
    p = Path(path)
    if p.is_file():
        return [p]
    if p.is_dir():
        files = sorted(p.glob("*.mcap"))
        if files:
            return files
        raise BagError(f"{p}: no .mcap file in this directory (not a bag)")
    raise BagError(f"{p}: no such bag")


@dataclasses.dataclass
class PathReference:
    """A reference read from a nav_msgs/Path: linear in time between the pose stamps."""

    times: np.ndarray        # (K,) s
    points: np.ndarray       # (K, 2) m

    def positions(self, t) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        return np.stack([np.interp(t, self.times, self.points[:, 0]),
                         np.interp(t, self.times, self.points[:, 1])], axis=1)


@dataclasses.dataclass
class Series:
    """Stamped samples: stamps [ns] (N,), and rows (N, k) of each field."""

    stamps: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray

    @property
    def t(self) -> np.ndarray:
        return self.stamps * 1e-9

    def as_tuple(self):
        return self.stamps, self.position, self.velocity


def _series(rows: list[tuple[int, tuple, tuple, tuple]], width: int) -> Series:
    rows = [r for r in rows if len(r[1]) == width or width == 0]
    if not rows:
        z = np.zeros((0, max(width, 1)))
        return Series(np.zeros(0, np.int64), z, z, z)
    stamps = np.asarray([r[0] for r in rows], dtype=np.int64)
    _, first = np.unique(stamps, return_index=True)     # resends: keep the first

    def mat(i):
        lens = {len(rows[j][i]) for j in first}
        if len(lens) != 1:
            return np.full((first.size, max(width, 1)), np.nan)
        return np.asarray([rows[j][i] for j in first], dtype=float).reshape(first.size, -1)
    return Series(stamps[first], mat(1), mat(2), mat(3))


@dataclasses.dataclass
class RunData:
    """Everything ``report`` needs, per robot namespace ('' for a single robot)."""

    scenario_text: str | None = None
    truth: dict = dataclasses.field(default_factory=dict)          # ns -> Series
    estimate: dict = dataclasses.field(default_factory=dict)       # ns -> Series
    commands: dict = dataclasses.field(default_factory=dict)       # ns -> Series (effort)
    # ns -> Series of joint_states: wheel angle, speed, applied torque (3 columns each)
    wheels: dict = dataclasses.field(default_factory=dict)
    plans: dict = dataclasses.field(default_factory=dict)          # ns -> PathReference
    obstacles: dict = dataclasses.field(default_factory=dict)      # ns -> [(stamp_ns, [ObstacleEstimate])]
    diagnostics: list = dataclasses.field(default_factory=list)    # (stamp_ns, name, {k: v})
    # ns -> [(stamp_ns, (K, 2) x-y [m])]: the controller's predicted path at each solve
    predicted_paths: dict = dataclasses.field(default_factory=dict)
    # ns -> [(stamp_ns, {obstacle id: (K, 2) predicted centres [m]})] (display strips)
    obstacle_predictions: dict = dataclasses.field(default_factory=dict)
    wall_time_s: float = 0.0       # between the first and the last ground truth sent
    sim_span_s: float = 0.0        # sim time covered by wall_time_s
    topic_counts: dict = dataclasses.field(default_factory=dict)


def _split(topic: str, suffix: str) -> str | None:
    """Namespace of ``topic`` if it is ``/<ns>/<suffix>`` or ``/<suffix>``, else None."""
    if topic == "/" + suffix:
        return ""
    if topic.endswith("/" + suffix):
        return topic[1:-len(suffix) - 1]
    return None


def _path_xy(msg) -> np.ndarray:
    """(K, 2) x-y [m] of a nav_msgs/Path."""
    return np.array([[p.pose.position.x, p.pose.position.y] for p in msg.poses],
                    dtype=float).reshape(-1, 2)


def _prediction_strips(msg) -> dict[int, np.ndarray]:
    """{obstacle id: (K, 2)} of the ``obstacle_predictions`` LINE_STRIP markers (``msg`` as
    the bag decoder builds it, without the message class's constants)."""
    from visualization_msgs.msg import Marker

    from ballbot_msgs_py.obstacle_markers import NS_PREDICTIONS
    return {m.id: np.array([[pt.x, pt.y] for pt in m.points], dtype=float).reshape(-1, 2)
            for m in msg.markers if m.ns == NS_PREDICTIONS and m.action == Marker.ADD}


def read_run(path: str | Path) -> RunData:
    """Read one run's bag; raise :class:`BagError` (one line) when it cannot be read."""
    import struct
    import zlib

    from mcap.exceptions import McapError
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from ballbot_msgs_py.analysis.run_metrics import real_time_factor
    from ballbot_msgs_py.obstacle_markers import decode

    data = RunData()
    joint = {topics.GROUND_TRUTH_STATE: {}, topics.ESTIMATE: {}, topics.WHEEL_TORQUE_CMD: {},
             topics.JOINT_STATES: {}}
    truth_times: list[tuple[int, int]] = []     # (stamp, publish time) of each ground truth [ns]
    for file in mcap_files(path):
        try:
            with open(file, "rb") as f:
                reader = make_reader(f, decoder_factories=[DecoderFactory()])
                for schema, channel, message, msg in reader.iter_decoded_messages():
                    topic = channel.topic
                    data.topic_counts[topic] = data.topic_counts.get(topic, 0) + 1
                    if topic == SCENARIO_TOPIC:
                        data.scenario_text = msg.data
                        continue
                    if topic == topics.DIAGNOSTICS:
                        stamp = to_ns(msg.header.stamp)
                        for st in msg.status:
                            data.diagnostics.append(
                                (stamp, st.name, {kv.key: kv.value for kv in st.values}))
                        continue
                    for suffix, table in joint.items():
                        ns = _split(topic, suffix)
                        if ns is not None:
                            table.setdefault(ns, []).append(
                                (to_ns(msg.header.stamp), tuple(msg.position),
                                 tuple(msg.velocity), tuple(msg.effort)))
                            if suffix == topics.GROUND_TRUTH_STATE:
                                truth_times.append((to_ns(msg.header.stamp), message.publish_time))
                            break
                    else:
                        ns = _split(topic, topics.PREDICTED_PATH)
                        if ns is not None:
                            data.predicted_paths.setdefault(ns, []).append(
                                (to_ns(msg.header.stamp), _path_xy(msg)))
                            continue
                        ns = _split(topic, topics.PLAN)
                        if ns is not None and msg.poses:
                            times = np.array([to_ns(p.header.stamp) * 1e-9 for p in msg.poses])
                            pts = np.array([[p.pose.position.x, p.pose.position.y]
                                            for p in msg.poses])
                            data.plans[ns] = PathReference(times, pts)
                            continue
                        ns = _split(topic, topics.OBSTACLES)
                        if ns is not None and msg.markers:
                            obs = decode(msg).obstacles
                            stamp = obs[0].stamp_ns if obs else to_ns(msg.markers[0].header.stamp)
                            data.obstacles.setdefault(ns, []).append((stamp, obs))
                            data.obstacle_predictions.setdefault(ns, []).append(
                                (stamp, _prediction_strips(msg)))
        except (McapError, OSError, ValueError, KeyError, EOFError, IndexError, struct.error,
                zlib.error, AttributeError, TypeError, UnicodeDecodeError) as exc:
            # a flipped byte surfaces from deep inside the CDR decoder as any of these
            raise BagError(f"{file}: cannot read bag: {exc.__class__.__name__}: {exc}") from None
    for suffix, attr, width in ((topics.GROUND_TRUTH_STATE, "truth", 5),
                                (topics.ESTIMATE, "estimate", 5),
                                (topics.WHEEL_TORQUE_CMD, "commands", 0),
                                (topics.JOINT_STATES, "wheels", 3)):
        setattr(data, attr, {ns: _series(rows, width) for ns, rows in joint[suffix].items()})
    if truth_times:
        stamps, logged = zip(*truth_times)
        data.sim_span_s, data.wall_time_s, _ = real_time_factor(stamps, logged)
    return data


def load_run_scenario(data: RunData, scenario_path: str | None):
    """The scenario of a run: from ``scenario_path`` if given, else the one in the bag."""
    from ballbot_msgs_py.scenario import load_scenario, scenario_from_mapping
    if scenario_path:
        return load_scenario(scenario_path)
    if data.scenario_text is None:
        raise BagError("the bag holds no /ballbot/scenario message; pass --scenario FILE")
    try:
        return scenario_from_mapping(yaml.safe_load(data.scenario_text))
    except (BallbotError, yaml.YAMLError) as exc:
        raise BagError(f"the scenario recorded in the bag is invalid: {exc}") from None
