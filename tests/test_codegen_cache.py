"""The compiled-function cache: where it lives, what it says, and what a crash leaves behind.

Every case runs in a fresh interpreter with its own empty ``XDG_CACHE_HOME``, so the notices and
files are those of a first run. The truth for "works" is the interpreted CasADi function: the
loaded object must give the same numbers.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

# A small function (compiles in well under a second) whose value we can check by hand.
BUILD = r"""
import json, sys, casadi
from ballbot_msgs_py import codegen_cache
x = casadi.SX.sym("x", 2)
fn = casadi.Function("cache_probe", [x], [casadi.vertcat(x[0] * x[1], casadi.sin(x[0]) + x[1] ** 2)])
out = codegen_cache.compiled(fn)
value = [float(v) for v in casadi.DM(out([0.5, 3.0])).full().ravel()]
print(json.dumps({"status": codegen_cache.last_status("cache_probe"), "value": value,
                  "external": out.is_a("external") if hasattr(out, "is_a") else None,
                  "dir": str(codegen_cache.cache_dir())}))
"""
EXPECTED = [1.5, 0.479425538604203 + 9.0]


def run_build(cache_home: Path, code: str = BUILD, **env_extra) -> tuple[dict, str]:
    env = {k: v for k, v in os.environ.items() if k != "BALLBOT_CACHE_DIR"}
    env.update(XDG_CACHE_HOME=str(cache_home), **env_extra)
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1]), proc.stderr


def objects(cache_home: Path) -> list[Path]:
    return sorted((cache_home / "ballbot").glob("cache_probe_*"))


def test_first_build_says_so_on_stderr_and_lands_under_xdg_cache_home(tmp_path):
    result, stderr = run_build(tmp_path)
    assert result["status"] == "built"
    assert result["value"] == pytest.approx(EXPECTED, abs=1e-12)
    assert result["dir"] == str(tmp_path / "ballbot")
    files = objects(tmp_path)
    assert [f.suffix for f in files] == [".so"], files
    assert "compiling cache_probe (#1) ..." in stderr
    assert "compiled cache_probe (#1) in" in stderr
    # the second run loads the object silently
    again, stderr = run_build(tmp_path)
    assert again["status"] == "cached" and again["value"] == result["value"]
    assert "compiling" not in stderr
    assert objects(tmp_path) == files


def test_a_leftover_temporary_file_is_never_loaded(tmp_path):
    run_build(tmp_path / "first")
    (final,) = objects(tmp_path / "first")
    # what a compile killed half-way leaves: a truncated object under the temporary name
    (tmp_path / "ballbot").mkdir()
    partial = tmp_path / "ballbot" / f"{final.name}.k1ll3d.tmp"
    partial.write_bytes(final.read_bytes()[:4096])
    result, stderr = run_build(tmp_path)
    assert result["status"] == "built" and result["value"] == pytest.approx(EXPECTED, abs=1e-12)
    assert "compiling cache_probe" in stderr
    assert (tmp_path / "ballbot" / final.name).read_bytes() == final.read_bytes()


@pytest.mark.parametrize("damage", ["truncated", "garbage"])
def test_a_corrupt_cached_object_is_rebuilt(tmp_path, damage):
    run_build(tmp_path)
    (final,) = objects(tmp_path)
    good = final.read_bytes()
    # truncated as by a full disk (loading it would SIGBUS), or not an object at all
    final.write_bytes(good[: len(good) // 3] if damage == "truncated" else b"not an ELF\n" * 99)
    result, stderr = run_build(tmp_path)
    assert "cannot be loaded" in stderr and "building it again" in stderr
    assert result["status"] == "built" and result["value"] == pytest.approx(EXPECTED, abs=1e-12)
    assert final.read_bytes() == good


def test_a_failed_compile_leaves_nothing_and_runs_interpreted(tmp_path):
    # a "compiler" that writes half an object to its -o file, then fails
    fake = tmp_path / "fake_cc"
    fake.write_text("#!/bin/sh\nwhile [ $# -gt 0 ]; do [ \"$1\" = -o ] && printf 'ELF-half' > \"$2\"; "
                    "shift; done\necho 'fake_cc: internal error' >&2\nexit 1\n")
    fake.chmod(0o755)
    result, stderr = run_build(tmp_path / "home", CC=str(fake))
    assert result["status"].startswith("interpreted (compile failed: fake_cc: internal error")
    assert result["value"] == pytest.approx(EXPECTED, abs=1e-12)
    assert "could not compile cache_probe" in stderr
    assert list((tmp_path / "home" / "ballbot").iterdir()) == []  # no .so, no .tmp


def test_precompile_fills_an_empty_cache_then_finds_it_full(tmp_path):
    code = ("import json, sys\nfrom ballbot_control import precompile\n"
            "served = precompile.precompile(only=['ESO'])\nprint(json.dumps(served))\n")
    served, stderr = run_build(tmp_path, code)
    assert served == {"eso_input_acceleration": "built", "eso_known_acceleration": "built"}
    assert "compiling eso_input_acceleration (1/2) ..." in stderr
    assert "compiling eso_known_acceleration (2/2) ..." in stderr
    names = sorted(p.name.rsplit("_", 1)[0] for p in (tmp_path / "ballbot").glob("*.so"))
    assert names == ["eso_input_acceleration", "eso_known_acceleration"]
    served, stderr = run_build(tmp_path, code)
    assert served == {"eso_input_acceleration": "cached", "eso_known_acceleration": "cached"}
    assert "compiling" not in stderr


def test_precompile_cli_help_and_bad_config_dir(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "ballbot_control.precompile", "--help"],
                          cwd=REPO, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and "XDG_CACHE_HOME" in proc.stdout
    proc = subprocess.run([sys.executable, "-m", "ballbot_control.precompile", "--config-dir",
                           str(tmp_path)], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and proc.stderr.startswith("precompile: error: ")


def test_buffered_call_gives_the_plain_calls_results_call_after_call():
    """The buffer's pointers must be set again before each evaluation; a stale pointer gives
    the previous call's result (what BufferedQp once did). The plain call is the truth."""
    import numpy as np

    from ballbot_msgs_py.codegen_cache import BufferedCall, compiled
    from ballbot_sim.dynamics import BallbotModel

    model = BallbotModel()
    rk4 = BufferedCall(compiled(model.rk4_function))
    known = BufferedCall(model.known_acceleration_function)       # interpreted works too
    rng = np.random.default_rng(3)
    for _ in range(20):
        x = rng.normal(scale=0.2, size=10)
        u = rng.normal(scale=2.0, size=3)
        d = rng.normal(scale=0.5, size=5)
        dt = float(rng.uniform(0.001, 0.02))
        np.testing.assert_allclose(rk4(x, u, d, dt), model.rk4_step(x, u, d, dt),
                                   rtol=1e-12, atol=1e-14)
        np.testing.assert_array_equal(known(x), model.known_acceleration(x))
    with pytest.raises(TypeError, match="takes 4 arguments"):
        rk4(np.zeros(10), np.zeros(3))
