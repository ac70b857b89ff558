"""Fault suite, files: damaged bags and bad YAML through the real command lines.

Every case runs the real CLI as a subprocess (``orchestrate.py info/play/report/run``,
``python -m <node> --ros-args --params-file bad.yaml``) and requires: a non-zero exit, exactly one line on
stderr that names the problem, and no Python traceback. A hypothesis fuzz test then drives the
scenario parser and the bag reader with random bytes (and random mutations of a valid bag): the
only exceptions allowed out are the project's ConfigError/BagError subclasses.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ballbot_msgs_py.bag.reader import BagReader
from ballbot_msgs_py.errors import BagError, BallbotError, ConfigError
from ballbot_msgs_py.scenario import load_scenario, scenario_from_mapping
from tests.bag_checks import mcap_file_of
from tests.test_bag_format import write_bag

pytestmark = [pytest.mark.faults]
REPO = Path(__file__).resolve().parent.parent
ORCH = [sys.executable, str(REPO / "orchestrate.py")]
PAPER_STATIC = REPO / "config" / "scenarios" / "paper_static.yaml"
NODE_MODULES = {"sim_node": "ballbot_sim.sim_node", "eso_node": "ballbot_control.eso_node",
                "obstacles_node": "ballbot_obstacles.obstacles_node"}


def _cli(cmd: list[str], timeout: float = 60.0) -> tuple[int, list[str], str]:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=REPO, env=env,
                         stdin=subprocess.DEVNULL)
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    return res.returncode, lines, res.stdout + res.stderr


def assert_one_line_failure(cmd: list[str], expect: str | None = None) -> str:
    """Run ``cmd``; it must exit non-zero with one stderr line and no traceback. Return the line."""
    code, lines, text = _cli(cmd)
    assert code != 0, f"{cmd} exited 0:\n{text}"
    assert "Traceback" not in text, text
    errors = [ln for ln in lines if "error:" in ln]
    # one error line; an informational "note:" line before it (play on a damaged bag) is allowed
    assert len(errors) == 1 and all(ln in errors or ": note: " in ln for ln in lines), \
        f"expected one error line on stderr, got:\n{text}"
    if expect is not None:
        assert expect.lower() in errors[0].lower(), errors[0]
    return errors[0]


# --- damaged bags ------------------------------------------------------------------------------

def _damaged_bags(root: Path) -> dict[str, Path]:
    """Each kind of damage, applied to a copy of a valid bag (or made from nothing)."""
    good = root / "good"
    write_bag(good, n=400, chunk_size=4096)
    data = mcap_file_of(good).read_bytes()
    out: dict[str, Path] = {}
    out["empty file"] = root / "empty.mcap"
    out["empty file"].write_bytes(b"")
    out["empty dir"] = root / "empty_dir"
    out["empty dir"].mkdir()
    out["random bytes"] = root / "random.mcap"
    out["random bytes"].write_bytes(os.urandom(20000))
    out["header only"] = root / "header.mcap"
    out["header only"].write_bytes(data[:9])
    out["garbage metadata.yaml"] = root / "badmeta"
    out["garbage metadata.yaml"].mkdir()
    (out["garbage metadata.yaml"] / "metadata.yaml").write_bytes(b"rosbag2_bagfile_information: [\n")
    (out["garbage metadata.yaml"] / "x_0.mcap").write_bytes(data)
    out["metadata.yaml names a missing file"] = root / "missing"
    out["metadata.yaml names a missing file"].mkdir()
    meta = yaml.safe_load((good / "metadata.yaml").read_text())
    (out["metadata.yaml names a missing file"] / "metadata.yaml").write_text(yaml.safe_dump(meta))
    return out


@pytest.fixture(scope="module")
def damaged(tmp_path_factory):
    return _damaged_bags(tmp_path_factory.mktemp("bags"))


@pytest.mark.parametrize("kind", ["empty file", "empty dir", "random bytes", "header only",
                                  "garbage metadata.yaml", "metadata.yaml names a missing file"])
@pytest.mark.parametrize("command", ["info", "play", "report"])
def test_unreadable_bag_is_one_line_and_nonzero(damaged, tmp_path, command, kind):
    cmd = ORCH + [command, str(damaged[kind])]
    if command == "report":
        cmd += ["--out", str(tmp_path / "report")]
    line = assert_one_line_failure(cmd)
    assert f"orchestrate.py {command}: error:" in line


def test_corrupted_and_truncated_bag_info_reports_the_readable_part(tmp_path):
    """A bag cut mid-chunk or with a flipped byte: ``info`` says what it can still read."""
    write_bag(tmp_path / "bag", n=400, chunk_size=2048)
    data = mcap_file_of(tmp_path / "bag").read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    flipped = bytearray(data)
    flipped[len(data) // 3] ^= 0xFF
    flip = tmp_path / "flip.mcap"
    flip.write_bytes(bytes(flipped))
    for path, extra in ((cut, []), (flip, ["--verify"])):
        code, lines, text = _cli(ORCH + ["info", str(path), *extra])
        assert "Traceback" not in text, text
        assert code == 1, text                         # 1 = damaged, the readable part shown
        assert "/js" in text, text
        errors = [ln for ln in lines if "error:" in ln]
        assert len(errors) == 1 and "damaged bag" in errors[0], text


def test_report_of_a_bag_with_a_corrupt_chunk_is_one_line(tmp_path):
    """A flipped byte inside a chunk is found only when the chunk is decoded: ``report`` must
    turn whatever the decoder raises into one BagError line."""
    write_bag(tmp_path / "bag", n=400, chunk_size=2048)
    data = bytearray(mcap_file_of(tmp_path / "bag").read_bytes())
    data[len(data) // 3] ^= 0xFF
    flip = tmp_path / "flip.mcap"
    flip.write_bytes(bytes(data))
    line = assert_one_line_failure(ORCH + ["report", str(flip), "--out", str(tmp_path / "r")])
    assert "orchestrate.py report: error:" in line


# --- bad YAML: scenario files (orchestrate.py run) and parameter files (nodes) -----------------

BAD_SCENARIOS = {
    "wrong type": ("duration: fifteen\n", "duration"),
    "unknown key": ("colour: red\n", "colour"),
    "missing field": (None, "reference"),
    "negative radius": (None, "radius"),
    "not yaml": ("name: [unclosed\n", "yaml"),
    "empty": ("", None),
    "binary": (b"\xff\xfe\x00\x81" * 64, None),
}


def _scenario_text(kind: str) -> bytes:
    base = PAPER_STATIC.read_text()
    if kind == "missing field":
        text = "\n".join(ln for ln in base.splitlines()
                         if not ln.startswith(("reference:", "  waypoints", "  speed")))
        return text.encode()
    if kind == "negative radius":
        return base.replace("radius: 0.3}", "radius: -0.3}", 1).encode()
    body = BAD_SCENARIOS[kind][0]
    if isinstance(body, bytes):
        return body
    if kind in ("wrong type", "unknown key"):
        data = yaml.safe_load(base)
        data.update(yaml.safe_load(body))
        return yaml.safe_dump(data).encode()
    return body.encode()


@pytest.mark.parametrize("kind", list(BAD_SCENARIOS))
def test_bad_scenario_file_is_refused_by_run_and_report(tmp_path, kind):
    path = tmp_path / "bad.yaml"
    path.write_bytes(_scenario_text(kind))
    expect = BAD_SCENARIOS[kind][1]
    line = assert_one_line_failure(ORCH + ["run", str(path), "--quiet"], expect)
    assert line.startswith("orchestrate.py run: error:"), line
    # the library call says the same, as the project's own error type
    with pytest.raises(ConfigError):
        load_scenario(path)


BAD_PARAMS = {
    "wrong type": ("{node}:\n  ros__parameters:\n    {key}: not-a-number\n", "{key}"),
    "unknown key": ("{node}:\n  ros__parameters:\n    no_such_key: 1\n", "no_such_key"),
    "out of range": ("{node}:\n  ros__parameters:\n    {key}: -5.0\n", "{key}"),
    "not a mapping": ("{node}: [1, 2, 3]\n", None),
    "not yaml": ("{node}:\n  ros__parameters: {{\n", "yaml"),
    "missing file": (None, "no_such_file"),
}
RANGE_KEY = {"sim_node": "torque_limit", "eso_node": "measurement_rate",
             "obstacles_node": "publish_rate"}


@pytest.mark.parametrize("node", list(NODE_MODULES))
@pytest.mark.parametrize("kind", list(BAD_PARAMS))
def test_bad_parameter_file_stops_the_node_with_one_line(tmp_path, node, kind):
    template, expect = BAD_PARAMS[kind]
    key = RANGE_KEY[node]
    path = tmp_path / ("no_such_file.yaml" if template is None else "bad.yaml")
    if template is not None:
        path.write_text(template.format(node=node, key=key))
    args = [sys.executable, "-m", NODE_MODULES[node], "--ros-args"]
    if node == "obstacles_node":
        args += ["-p", f"scenario_file:={PAPER_STATIC}"]
    args += ["--params-file", str(path)]
    code, lines, text = _cli(args)
    assert code == 2, text
    assert "Traceback" not in text and len(lines) == 1, text
    assert lines[0].startswith(f"{node}: error:"), lines[0]
    if expect is not None:
        assert expect.format(key=key) in lines[0], lines[0]


def test_missing_required_parameter_is_named(tmp_path):
    """obstacles_node has one required parameter (scenario_file)."""
    line = assert_one_line_failure([sys.executable, "-m", "ballbot_obstacles.obstacles_node"],
                                   "scenario_file")
    assert line.startswith("obstacles_node: error:")


def test_bad_params_override_file_for_run_is_one_line(tmp_path):
    path = tmp_path / "over.yaml"
    path.write_text("warp_drive:\n  ros__parameters:\n    speed: 9\n")
    assert_one_line_failure(ORCH + ["run", str(PAPER_STATIC), "--params", str(path), "--quiet"],
                            "warp_drive")


# --- fuzzing: only the project's error types may come out ------------------------------------

FUZZ = settings(max_examples=150, deadline=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture,
                                       HealthCheck.too_slow])


@FUZZ
@given(data=st.binary(max_size=4000))
def test_fuzz_scenario_parser_with_random_bytes(tmp_path, data):
    path = tmp_path / "fuzz.yaml"
    path.write_bytes(data)
    try:
        load_scenario(path)
    except ConfigError as exc:
        assert "\n" not in str(exc).strip(), str(exc)


_yaml_scalars = st.one_of(st.none(), st.booleans(), st.integers(-10**6, 10**6),
                          st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=8))
_yaml_values = st.recursive(_yaml_scalars, lambda inner: st.one_of(
    st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=10), inner, max_size=4)),
    max_leaves=20)
_keys = st.sampled_from(["name", "duration", "robot_radius", "initial_state", "reference",
                         "waypoints", "speed", "disturbance", "obstacles", "position", "velocity",
                         "radius", "robots", "namespace", "obstacle_noise_std"])


@FUZZ
@given(data=st.dictionaries(_keys, _yaml_values, max_size=8),
       base=st.booleans())
def test_fuzz_scenario_structure(data, base):
    """Structured fuzz: valid-looking keys with random values, optionally over a valid file."""
    mapping = yaml.safe_load(PAPER_STATIC.read_text()) if base else {}
    mapping.update(data)
    try:
        scenario_from_mapping(mapping)
    except ConfigError:
        pass


@pytest.fixture(scope="module")
def valid_bag_bytes(tmp_path_factory):
    root = tmp_path_factory.mktemp("fuzzbag")
    write_bag(root / "bag", n=120, chunk_size=1024)
    return mcap_file_of(root / "bag").read_bytes()


def _read_everything(path: Path) -> int:
    reader = BagReader(path)
    return sum(1 for _ in reader.messages())


@FUZZ
@given(data=st.binary(max_size=6000))
def test_fuzz_bag_reader_with_random_bytes(tmp_path, data):
    path = tmp_path / "fuzz.mcap"
    path.write_bytes(data)
    try:
        _read_everything(path)
    except BagError as exc:
        assert "\n" not in str(exc).strip(), str(exc)


@FUZZ
@given(edits=st.lists(st.tuples(st.floats(0.0, 1.0), st.integers(0, 255)), min_size=1,
                      max_size=8),
       cut=st.one_of(st.none(), st.floats(0.0, 1.0)))
def test_fuzz_bag_reader_with_mutated_valid_bags(tmp_path, valid_bag_bytes, edits, cut):
    """Random byte overwrites (and a truncation) of a valid bag: read it, or a BagError."""
    data = bytearray(valid_bag_bytes)
    for where, value in edits:
        data[min(int(where * len(data)), len(data) - 1)] = value
    if cut is not None:
        data = data[: int(cut * len(data))]
    path = tmp_path / "mut.mcap"
    path.write_bytes(bytes(data))
    for verify in (False, True):
        try:
            reader = BagReader(path, verify=verify)
            sum(1 for _ in reader.messages())
        except BagError as exc:
            assert isinstance(exc, BallbotError)
