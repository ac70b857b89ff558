"""Compile CasADi Functions to C once and cache the shared objects on disk.

``compiled(fn)`` generates C code for ``fn``, hashes it, and builds
``<cache>/<name>_<hash>.so`` with the system C compiler unless it already exists; it then loads it
with ``casadi.external``. Start-up stays fast after the first run, and a changed model or problem
changes the hash, so a stale object is never used. If no compiler is available the plain
(interpreted) function is returned, and :func:`last_status` says why.

The cache lives in ``$BALLBOT_CACHE_DIR`` or ``${XDG_CACHE_HOME:-~/.cache}/ballbot``: never in
site-packages or an install space, which may be read-only. ``make venv`` fills it ahead of time
(``python -m ballbot_control.precompile``).

Crash safety: the compiler writes ``<name>_<hash>.so.<random>.tmp`` in the cache folder, and only
a complete object is renamed (``os.replace``, atomic on one file system) to the final name. An
interrupted compile therefore leaves at most a ``.tmp`` file, which is never loaded (and is
removed when the compile is interrupted by an exception). A final file that is nevertheless
damaged (truncated by a full disk, overwritten by hand) is reported on stderr, deleted and built
again, once: before loading, the ELF headers must account for the whole file (a truncated
shared object would crash the process with SIGBUS inside ``dlopen``, not raise), and a file the
loader still rejects is treated the same way.

Compiling takes seconds to tens of seconds per function, so every build says so on stderr:
``nmpc_node: compiling nmpc_rti_10x50000us_4obs (1/3) ...``, a line every 10 s while the compiler
runs, and the elapsed time at the end.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import casadi

from ballbot_msgs_py.lifeline import die_with_parent

_STATUS: dict[str, str] = {}
_BUILDS = [0]  # functions built by this process so far, for the notices outside a batch
_BATCH: list[dict] = []  # the open batch() records, innermost last
#: Seconds between "still compiling" lines.
HEARTBEAT_S = 10.0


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


def _serve(name: str, status: str) -> None:
    _STATUS[name] = status
    for record in _BATCH:
        record["served"][name] = status


def last_status(name: str) -> str:
    """How the last :func:`compiled` call for ``name`` was served: cached, built, interpreted."""
    return _STATUS.get(name, "unknown")


@contextlib.contextmanager
def batch(total: int):
    """Number the functions prepared inside as k of ``total`` in the compile notices.

    Every :func:`compiled` call inside counts, cached or not, so ``(3/6)`` means the third of
    the six functions a caller (``ballbot_control.precompile``) is preparing. Yields a dict that
    fills with ``{function name: how it was served}`` for the calls inside.
    """
    record = {"seen": 0, "total": int(total), "served": {}}
    _BATCH.append(record)
    try:
        yield record["served"]
    finally:
        _BATCH.pop()


def _program() -> str:
    """The running command's name for notices (``nmpc_node``, ``ballbot``, ``pytest``)."""
    name = os.path.basename(sys.argv[0] or "")
    if name in ("", "-", "-c"):
        return "ballbot"
    return name[:-3] if name.endswith(".py") else name


def _notice(text: str) -> None:
    print(f"{_program()}: {text}", file=sys.stderr, flush=True)


def _looks_complete(path: Path) -> bool:
    """Whether ``path`` is an ELF object whose segments and section table lie inside the file.

    Loading a truncated shared object faults (SIGBUS) instead of failing, so this is checked
    first. Non-ELF platforms are not checked (the loader's own error then decides).
    """
    size = path.stat().st_size
    with path.open("rb") as handle:
        head = handle.read(64)
        if head[:4] != b"\x7fELF":
            return sys.platform not in ("linux", "freebsd") and size > 0
        wide, order = head[4] == 2, "<" if head[5] == 1 else ">"
        if wide:
            phoff, shoff = struct.unpack_from(order + "QQ", head, 32)
            phentsize, phnum, shentsize, shnum = struct.unpack_from(order + "HHHH", head, 54)
        else:
            phoff, shoff = struct.unpack_from(order + "II", head, 28)
            phentsize, phnum, shentsize, shnum = struct.unpack_from(order + "HHHH", head, 42)
        if shoff + shentsize * shnum > size or phoff + phentsize * phnum > size:
            return False
        handle.seek(phoff)
        table = handle.read(phentsize * phnum)
    for i in range(phnum):
        if wide:
            offset, filesz = struct.unpack_from(order + "Q8x8xQ", table, i * phentsize + 8)
        else:
            offset, filesz = struct.unpack_from(order + "I8xI", table, i * phentsize + 4)
        if offset + filesz > size:
            return False
    return True


def _compile(compiler: str, flags: tuple[str, ...], source: Path, target: Path, label: str) -> str:
    """Build ``target`` atomically; return "" on success, else the compiler's complaint."""
    fd, partial = tempfile.mkstemp(dir=target.parent, prefix=target.name + ".", suffix=".tmp")
    os.close(fd)
    start = time.monotonic()
    _notice(f"compiling {label} ... (first use; cached in {target.parent})")
    try:
        # die_with_parent: a node killed mid-compile (even by SIGKILL) takes its compiler along
        proc = subprocess.Popen([compiler, *flags, "-shared", "-fPIC", "-o", partial, str(source)],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                preexec_fn=die_with_parent(signal.SIGKILL))
        while True:
            try:
                _, err = proc.communicate(timeout=HEARTBEAT_S)
                break
            except subprocess.TimeoutExpired:
                _notice(f"still compiling {label}: {time.monotonic() - start:.0f} s")
        if proc.returncode != 0:
            return err.strip()[:200] or f"{compiler} exited with {proc.returncode}"
        os.replace(partial, target)  # atomic: no process ever loads a partial file
        partial = ""
        _notice(f"compiled {label} in {time.monotonic() - start:.1f} s")
        return ""
    finally:
        if partial:  # failed or interrupted (Ctrl-C, an exception): leave nothing behind
            Path(partial).unlink(missing_ok=True)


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

    Notes
    -----
    A build prints ``<program>: compiling <name> (k/n) ...`` on stderr (k of n inside a
    :func:`batch`, else ``#k``: the k-th function this process builds), a line every
    :data:`HEARTBEAT_S` seconds while the compiler runs, and the elapsed time when done.
    """
    name = fn.name()
    if _BATCH:
        _BATCH[-1]["seen"] += 1
    compiler = shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")
    if not enabled or compiler is None:
        _serve(name, "interpreted" if enabled is False else "interpreted (no C compiler)")
        return fn
    with tempfile.TemporaryDirectory() as tmp:
        c_name = f"{name}.c"
        cwd = os.getcwd()
        os.chdir(tmp)
        try:
            fn.generate(c_name, {"with_header": False, "mex": False})
        finally:
            os.chdir(cwd)
        source = Path(tmp, c_name)
        digest = hashlib.sha256(source.read_bytes() + " ".join(flags).encode()
                                + casadi.__version__.encode())
        target = cache_dir() / f"{name}_{digest.hexdigest()[:16]}.so"
        for attempt in (1, 2):
            if target.exists():
                try:
                    if not _looks_complete(target):
                        raise RuntimeError("truncated or not a shared object")
                    loaded = casadi.external(name, str(target))
                except RuntimeError as exc:
                    if attempt == 2:
                        raise
                    _notice(f"cached {target} cannot be loaded "
                            f"({str(exc).splitlines()[0][:120]}); building it again")
                    target.unlink(missing_ok=True)
                else:
                    _serve(name, "cached" if attempt == 1 else "built")
                    return loaded
            _BUILDS[0] += 1
            label = (f"{name} ({_BATCH[-1]['seen']}/{_BATCH[-1]['total']})" if _BATCH
                     else f"{name} (#{_BUILDS[0]})")
            error = _compile(compiler, flags, source, target, label)
            if error:
                _serve(name, f"interpreted (compile failed: {error})")
                _notice(f"could not compile {name}, running it interpreted: {error.splitlines()[0]}")
                return fn
    raise AssertionError("unreachable")  # pragma: no cover


def point_buffer(buffer, inputs, outputs) -> None:
    """Point a CasADi ``Function.buffer()`` at the memoryviews ``inputs`` and ``outputs`` again.

    Do it before every evaluation: a CasADi function may use its argument and result pointer
    arrays as scratch (hpipm's does: a buffer pointed once solved its second QP from wrong
    data, measured), so they are stale after a call.
    """
    for i, view in enumerate(inputs):
        buffer.set_arg(i, view)
    for i, view in enumerate(outputs):
        buffer.set_res(i, view)


class BufferedCall:
    """``fn`` called on preallocated dense arrays through CasADi's ``Function.buffer()``.

    A plain call converts every argument to a ``DM`` and every result back (about 40-70 us for
    a small compiled function here); through the buffer a call is a copy into the input
    arrays and the evaluation (4-11 us for the model evaluations of the controller, measured).

    Parameters
    ----------
    fn : casadi.Function
        Dense inputs and outputs; compiled (:func:`compiled`) or not.

    Notes
    -----
    The buffer's pointers are set again before every evaluation (:func:`point_buffer`).
    """

    def __init__(self, fn: casadi.Function):
        import numpy as np

        self.function = fn
        self._inputs = [np.zeros(fn.nnz_in(i)) for i in range(fn.n_in())]
        self._outputs = [np.zeros(fn.nnz_out(i)) for i in range(fn.n_out())]
        self._buffer, self._evaluate = fn.buffer()
        self._input_views = [memoryview(a) for a in self._inputs]
        self._output_views = [memoryview(a) for a in self._outputs]

    def __call__(self, *args):
        """Evaluate at ``args`` (numbers or arrays, one per input); returns a copy of the first
        output as a flat float array."""
        if len(args) != len(self._inputs):
            raise TypeError(f"{self.function.name()} takes {len(self._inputs)} arguments, "
                            f"got {len(args)}")
        for array, value in zip(self._inputs, args):
            array[:] = value
        point_buffer(self._buffer, self._input_views, self._output_views)
        self._evaluate()
        return self._outputs[0].copy()
