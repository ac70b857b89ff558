"""Bag benchmark: BagWriter throughput in-process, and the live recorder's throughput and losses.

``run(quick=False) -> dict`` prints a markdown table. The live part starts ``orchestrate.py
record`` and a publisher process (tests/bag_graph.py) that sends a fixed number of messages at a
fixed rate after the recorder has subscribed, then compares the bag's counts with what was sent.
Run alone: ``python -m tests.bench --only bag`` (or ``python -m tests.bench_bag [--quick]``).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def bench_writer(n: int, size: int) -> dict:
    """Pure BagWriter: n serialized JointState messages of ``size`` positions."""
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    from ballbot_msgs_py.bag.writer import BagWriter

    data = serialize_message(JointState(name=["x", "y", "phi_x", "phi_y", "phi_z"][: min(5, size)],
                                        position=[1.0] * size))
    out = Path(tempfile.mkdtemp(prefix="bench_bag_")) / "w"
    writer = BagWriter(out)
    writer.add_topic("/bench", "sensor_msgs/msg/JointState")
    t0 = time.perf_counter()
    base = time.time_ns()
    for i in range(n):
        writer.write("/bench", data, base + i * 1000, base + i * 1000)
    writer.close()
    dt = time.perf_counter() - t0
    return {"messages": n, "message_bytes": len(data), "seconds": round(dt, 3),
            "msgs_per_s": round(n / dt), "mb_per_s": round(n * len(data) / dt / 1e6, 1)}


def bench_recorder(rate: float, seconds: float, size: int, topics: int = 1) -> dict:
    """Record ``topics`` topics each at ``rate`` Hz for ``seconds`` with ``size``-float messages."""
    from ballbot_msgs_py.bag.reader import BagReader

    work = Path(tempfile.mkdtemp(prefix="bench_rec_"))
    bag = work / "bag"
    names = [f"/bench/t{k}" for k in range(topics)]
    env = dict(os.environ, PYTHONUNBUFFERED="1",
               PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    rec_log = open(work / "rec.err", "wb")
    rec = subprocess.Popen([sys.executable, str(REPO / "orchestrate.py"), "record", "-o", str(bag),
                            "--topics", *names], cwd=REPO, env=env, stderr=rec_log,
                           stdout=subprocess.DEVNULL, start_new_session=True)
    count = int(rate * seconds)
    pub_cmd = [sys.executable, "-m", "tests.bag_graph", "pub", "--size", str(size),
               "--distinct", "50", "--out", str(work / "pub.json"), "--wait-subscribers", "30"]
    for name in names:
        pub_cmd += ["--topic", f"{name}:sensor_msgs/msg/JointState:{rate}:{count}"]
    cpu0 = _cpu(rec.pid)
    pub = subprocess.run(pub_cmd, cwd=REPO, env=env, capture_output=True, timeout=seconds + 90)
    cpu1 = _cpu(rec.pid)
    time.sleep(0.5)
    os.killpg(rec.pid, signal.SIGINT)
    try:
        rec.wait(30)
    except subprocess.TimeoutExpired:
        os.killpg(rec.pid, signal.SIGKILL)
        rec.wait()
    rec_log.close()
    if pub.returncode != 0 or not (work / "pub.json").exists():
        return {"error": "publisher failed: " + pub.stderr.decode(errors="replace")[-300:]}
    sent = json.loads((work / "pub.json").read_text())
    info = BagReader(bag).info
    recorded = sum(t.message_count for t in info.topics if t.name in names)
    published = sum(sent["published"].values())
    elapsed = sent["seconds"]
    msg_bytes = _message_bytes(bag, names[0])
    return {
        "topics": topics, "rate_hz_per_topic": rate, "message_bytes": msg_bytes,
        "published": published, "recorded": recorded, "lost": published - recorded,
        "msgs_per_s": round(recorded / elapsed), "mb_per_s": round(recorded * msg_bytes / elapsed / 1e6, 2),
        "recorder_cpu_percent": round(100 * (cpu1 - cpu0) / elapsed) if cpu0 is not None and cpu1 is not None else None,
    }


def _message_bytes(bag: Path, topic: str) -> int:
    from ballbot_msgs_py.bag.reader import BagReader
    for msg in BagReader(bag).messages(topics=[topic]):
        return len(msg.data)
    return 0


def _cpu(pid: int) -> float | None:
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


def run(quick: bool = False) -> dict:
    results: dict = {"writer": bench_writer(20_000 if quick else 200_000, 5),
                     "writer_large": bench_writer(2_000 if quick else 20_000, 1000)}
    cases = ([(2000, 3, 5, 1)] if quick else
             [(2000, 5, 5, 1), (1000, 5, 5, 5), (5000, 5, 5, 1), (10000, 5, 5, 1),
              (500, 5, 8000, 1)])
    results["recorder"] = [bench_recorder(rate, secs, size, topics)
                           for rate, secs, size, topics in cases]
    print("| case | msgs | bytes/msg | lost | msgs/s | MB/s | recorder CPU % |")
    print("|---|---|---|---|---|---|---|")
    for key in ("writer", "writer_large"):
        w = results[key]
        print(f"| BagWriter in-process ({key}) | {w['messages']} | {w['message_bytes']} | 0 | "
              f"{w['msgs_per_s']} | {w['mb_per_s']} | - |")
    for r in results["recorder"]:
        if "error" in r:
            print(f"| recorder | error: {r['error']} | | | | | |")
            continue
        print(f"| recorder {r['topics']} x {r['rate_hz_per_topic']:g} Hz | {r['recorded']}/"
              f"{r['published']} | {r['message_bytes']} | {r['lost']} | {r['msgs_per_s']} | "
              f"{r['mb_per_s']} | {r['recorder_cpu_percent']} |")
    return results


if __name__ == "__main__":
    from tests.ros_harness import isolate_environment
    isolate_environment()
    run(quick="--quick" in sys.argv)
