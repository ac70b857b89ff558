"""What a Foxglove viewer costs the control loop: lockstep RTF of paper_moving without the bridge,
with the bridge and no client, and with the bridge and a ws-protocol client (Node, decoding)
subscribed to every topic of docs/foxglove_layout.json. The three are interleaved, so a machine
whose load drifts biases none of them; medians over the rounds."""

from __future__ import annotations

import json
import shutil
import statistics
import subprocess
import tempfile
from pathlib import Path

from tests.bench_closed_loop import _orchestrate
from tests.foxglove_js import JS, free_port

LAYOUT = Path(__file__).resolve().parent.parent / "docs" / "foxglove_layout.json"


def layout_topics() -> list[str]:
    """Every topic the layout shows (3D topics, and the topics of the plot paths)."""
    layout = json.loads(LAYOUT.read_text())
    out = []
    for config in layout["configById"].values():
        out += list(config.get("topics", {}))
        for series in config.get("paths", []):
            value = series["value"]
            cut = min(i for i in (value.find("."), value.find("["), len(value)) if i >= 0)
            out.append(value[:cut])
    return sorted(set(out))


def _with_client(node: str, out: Path) -> tuple[dict, int]:
    port = free_port()
    with open(out.with_suffix(".counts"), "w") as counts:
        client = subprocess.Popen([node, str(JS / "live_client.mjs"), f"ws://127.0.0.1:{port}",
                                   "600", "--count", *layout_topics()],
                                  stdout=counts, stderr=subprocess.DEVNULL, cwd=JS)
        try:
            summary = _orchestrate(["--foxglove", str(port)], out)
            client.wait(timeout=30)
        finally:
            if client.poll() is None:
                client.kill()
                client.wait()
    text = out.with_suffix(".counts").read_text().strip()
    return summary, sum(json.loads(text).values()) if text else 0


def run(quick: bool = False) -> dict:
    node = shutil.which("node")
    if node is None or not (JS / "node_modules").is_dir():
        print("skipped: needs Node and `make js-deps` (npm ci in tests/js)")
        return {"skipped": "no node or tests/js/node_modules"}
    rounds = 1 if quick else 3
    rtf = {"no_bridge": [], "bridge_no_client": [], "bridge_and_client": []}
    forwarded = []
    with tempfile.TemporaryDirectory(prefix="bench_foxglove_") as tmp:
        for k in range(rounds):
            base = Path(tmp) / str(k)
            rtf["no_bridge"].append(_orchestrate([], base / "a")["real_time_factor"])
            rtf["bridge_no_client"].append(
                _orchestrate(["--foxglove", str(free_port())], base / "b")["real_time_factor"])
            summary, count = _with_client(node, base / "c")
            rtf["bridge_and_client"].append(summary["real_time_factor"])
            forwarded.append(count)
    result = {key: round(statistics.median([v for v in values if v is not None] or [0.0]), 3)
              for key, values in rtf.items()}
    result["rounds"] = {key: [None if v is None else round(v, 3) for v in values]
                        for key, values in rtf.items()}
    result["messages_to_client"] = forwarded
    print("| lockstep paper_moving | RTF (median of %d) | rounds |" % rounds)
    print("|---|---|---|")
    for key, label in (("no_bridge", "no bridge"), ("bridge_no_client", "bridge, no client"),
                       ("bridge_and_client", f"bridge + client on {len(layout_topics())} topics")):
        print(f"| {label} | {result[key]:.3f} | {', '.join(f'{v:.3f}' for v in rtf[key] if v)} |")
    print(f"\nmessages forwarded to the client per run: {forwarded}")
    return result
