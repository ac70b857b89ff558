"""Compile CasADi Functions to C once and cache the shared objects on disk.

``compiled(fn)`` generates C code for ``fn``, hashes it, and builds
``<cache>/<name>_<hash>.so`` with the system C compiler unless it already exists; it then loads it
with ``casadi.external``. Start-up stays fast after the first run, and a changed model or problem
changes the hash, so a stale object is never used. If no compiler is available the plain
(interpreted) function is returned, and :func:`last_status` says why.

The cache lives in ``$BALLBOT_CACHE_DIR`` or ``${XDG_CACHE_HOME:-~/.cache}/ballbot``: never in
site-packages or an install space, which may be read-only.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import casadi

_STATUS: dict[str, str] = {}


def cache_dir() -> Path:
    """The directory holding compiled objects (created on demand)."""
    env = os.environ.get("BALLBOT_CACHE_DIR")
    if env:
        path = Path(env)
    else:
        xdg = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
        path = Path(xdg) / "ballbot"
    path.mkdir(parents=True, exist_ok=True)
    return path


def last_status(name: str) -> str:
    """How the last :func:`compiled` call for ``name`` was served: cached, built, interpreted."""
    return _STATUS.get(name, "unknown")


def compiled(fn: casadi.Function, flags: tuple[str, ...] = ("-O2",),
             enabled: bool = True) -> casadi.Function:
    """Return ``fn`` compiled to native code, cached on disk; ``fn`` itself if that is impossible.

    Parameters
    ----------
    fn : casadi.Function
        Any code-generatable function (SX functions, or MX functions of such).
    flags : tuple of str
        Extra compiler flags; part of the cache key.
    enabled : bool
        False returns ``fn`` unchanged (for comparisons in benchmarks).
    """
    name = fn.name()
    compiler = shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")
    if not enabled or compiler is None:
        _STATUS[name] = "interpreted" if enabled is False else "interpreted (no C compiler)"
        return fn
    with tempfile.TemporaryDirectory() as tmp:
        c_name = f"{name}.c"
        cwd = os.getcwd()
        os.chdir(tmp)
        try:
            fn.generate(c_name, {"with_header": False, "mex": False})
        finally:
            os.chdir(cwd)
        source = Path(tmp, c_name).read_bytes()
        digest = hashlib.sha256(source + " ".join(flags).encode() + casadi.__version__.encode())
        target = cache_dir() / f"{name}_{digest.hexdigest()[:16]}.so"
        if target.exists():
            _STATUS[name] = "cached"
        else:
            partial = target.with_suffix(f".{os.getpid()}.tmp")
            result = subprocess.run(
                [compiler, *flags, "-shared", "-fPIC", "-o", str(partial), str(Path(tmp, c_name))],
                capture_output=True, text=True)
            if result.returncode != 0:
                _STATUS[name] = f"interpreted (compile failed: {result.stderr.strip()[:200]})"
                return fn
            os.replace(partial, target)  # atomic: concurrent processes never load a partial file
            _STATUS[name] = "built"
    return casadi.external(name, str(target))
