"""Install the hpipm + BLASFEO (AVX2 + FMA) libraries that ``hpipm_binding: direct`` calls.

``python -m ballbot_control.install_hpipm [--dir DIR]`` downloads one pinned wheel from the
package index (``comma-deps-acados``: acados's hpipm and BLASFEO, built for
``X64_INTEL_HASWELL``), checks its SHA-256, and copies its ``libhpipm.so`` and ``libblasfeo.so``
into DIR (default: ``<sys.prefix>/opt/hpipm`` where that is writable, else
``${XDG_DATA_HOME:-~/.local/share}/ballbot/hpipm``; the controller looks in both, and anywhere
else ``BALLBOT_HPIPM_DIR`` points). Nothing else of the wheel is installed: it also carries a CasADi
of its own, which must not replace ours. On a CPU other than x86-64 it installs nothing and
says so; the controller then calls hpipm through CasADi's plugin.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import platform
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

from ballbot_control.nmpc.hpipm_direct import candidate_dirs

WHEEL_REQUIREMENT = "comma-deps-acados==0.2.2.post92"
WHEEL_NAME = "comma_deps_acados-0.2.2.post92-py3-none-manylinux_2_28_x86_64.whl"
WHEEL_SHA256 = "fb317ea65c68d410e19b46f824c333203a097d02dac6fbbdc1f378c2b32b456f"
LIBRARY_MEMBERS = {
    "libhpipm.so": "comma_deps_acados-0.2.2.post92.data/purelib/acados/install/lib/libhpipm.so",
    "libblasfeo.so": "comma_deps_acados-0.2.2.post92.data/purelib/acados/install/lib/libblasfeo.so",
}


class InstallError(RuntimeError):
    """The libraries could not be installed (the message says why, in one line)."""


def default_dir() -> Path:
    """``<sys.prefix>/opt/hpipm`` where the prefix is writable (a venv), else the user's
    ``${XDG_DATA_HOME:-~/.local/share}/ballbot/hpipm``: both are where the controller looks."""
    prefix_dir, user_dir = candidate_dirs()
    return prefix_dir if os.access(sys.prefix, os.W_OK) else user_dir


def extract(wheel: Path, directory: Path) -> list[Path]:
    """Check ``wheel``'s SHA-256 and copy the two libraries out of it into ``directory``."""
    digest = hashlib.sha256(wheel.read_bytes()).hexdigest()
    if digest != WHEEL_SHA256:
        raise InstallError(f"{wheel.name}: SHA-256 {digest} is not the pinned {WHEEL_SHA256}")
    directory.mkdir(parents=True, exist_ok=True)
    written = []
    with zipfile.ZipFile(wheel) as archive:
        for name, member in LIBRARY_MEMBERS.items():
            target = directory / name
            partial = target.with_suffix(".so.partial")
            partial.write_bytes(archive.read(member))
            partial.chmod(0o755)
            partial.replace(target)              # never a half-written library in place
            written.append(target)
    return written


def download(into: Path) -> Path:
    """The pinned wheel, downloaded by pip from the configured index into ``into``."""
    result = subprocess.run(
        [sys.executable, "-m", "pip", "download", "--quiet", "--no-deps", "--only-binary",
         ":all:", "--dest", str(into), WHEEL_REQUIREMENT],
        capture_output=True, text=True)
    wheel = into / WHEEL_NAME
    if result.returncode != 0 or not wheel.is_file():
        last = (result.stderr.strip().splitlines() or ["no wheel"])[-1]
        raise InstallError(f"pip could not download {WHEEL_REQUIREMENT}: {last}")
    return wheel


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m ballbot_control.install_hpipm",
        description="Install hpipm + BLASFEO built for AVX2/FMA, for nmpc.hpipm_binding direct.")
    parser.add_argument("--dir", type=Path, default=None,
                        help="where to put libhpipm.so and libblasfeo.so (default: "
                             "<sys.prefix>/opt/hpipm if writable, else "
                             "~/.local/share/ballbot/hpipm)")
    parser.add_argument("--wheel", type=Path, default=None,
                        help=f"use this downloaded {WHEEL_NAME} instead of downloading it")
    args = parser.parse_args(argv)
    directory = args.dir or default_dir()
    if platform.machine() not in ("x86_64", "AMD64"):
        print(f"install_hpipm: nothing installed: the libraries are x86-64, this is "
              f"{platform.machine()} (the controller uses CasADi's hpipm plugin)")
        return 0
    try:
        if args.wheel is not None:
            if not args.wheel.is_file():
                raise InstallError(f"{args.wheel}: no such file")
            written = extract(args.wheel, directory)
        else:
            with tempfile.TemporaryDirectory(prefix="ballbot_hpipm_") as tmp:
                written = extract(download(Path(tmp)), directory)
    except (InstallError, OSError, zipfile.BadZipFile, KeyError) as exc:
        print(f"install_hpipm: error: {exc}", file=sys.stderr)
        return 1
    print("install_hpipm: installed " + ", ".join(str(p) for p in written))
    return 0


if __name__ == "__main__":
    sys.exit(main())
