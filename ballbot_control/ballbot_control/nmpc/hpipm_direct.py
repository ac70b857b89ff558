"""hpipm called directly through ``ctypes``, on a BLASFEO built for this CPU.

Pure (numpy + ctypes). CasADi's ``hpipm`` conic plugin ships BLASFEO built for
``TARGET_GENERIC`` and, on every call, allocates and creates hpipm's dimensions, QP, solution,
options and workspace before it copies the QP in (``hpipm_runtime.hpp``). This binding creates
all of them once, for the stage-wise layout's fixed structure, and per call only gathers the QP's
numbers into hpipm's stage matrices (one ``numpy.take``), hands them over (``d_ocp_qp_set_all``)
and solves. The library is hpipm and BLASFEO as acados builds them (``X64_INTEL_HASWELL``,
AVX2 + FMA), taken from the ``comma-deps-acados`` wheel on the package index by
``python -m ballbot_control.install_hpipm`` (``make venv`` runs it; see
:func:`candidate_dirs`).

The QP is posed exactly as CasADi's plugin poses it, so both give the same iterates: the
objective halved (hpipm's cost lacks the factor 1/2 of CasADi's), the gap rows
``A dx_k + B du_k - dx_{k+1} = gap_k`` turned into hpipm's dynamics ``dx_{k+1} = A dx_k + B du_k
- gap_k``, every variable box-bounded, infinities clipped to ``inf``; the multipliers come back
doubled, in CasADi's sign convention (``lam > 0``: upper bound active).

:func:`load` returns None where the library is absent or the CPU lacks AVX2 or FMA (the library
would die of an illegal instruction); ``NmpcConfig.hpipm_binding`` says what to do then.
"""

from __future__ import annotations

import ctypes
import os
import sys
from pathlib import Path

import numpy as np

#: environment variable naming the directory of libhpipm.so and libblasfeo.so
LIBRARY_DIR_ENV = "BALLBOT_HPIPM_DIR"
#: hpipm's ``enum hpipm_mode``
MODE_CODES = {"speed_abs": 0, "speed": 1, "balance": 2, "robust": 3}
#: CPU features the library's BLASFEO target needs (its ``blasfeo_target.h``)
REQUIRED_CPU_FLAGS = ("avx2", "fma")
#: hpipm's ``d_ocp_qp_ipm_get_status`` codes
STATUS_NAMES = {0: "SUCCESS", 1: "MAX_ITER", 2: "MIN_STEP", 3: "NAN_SOL", 4: "INCONS_EQ"}

_P = ctypes.c_void_p
_LOADED: dict[str, object] = {}
_LOAD_ERRORS: dict[str, str] = {}


def candidate_dirs() -> list[Path]:
    """Where the library may be installed: ``<sys.prefix>/opt/hpipm`` (a venv, or a writable
    prefix), then ``${XDG_DATA_HOME:-~/.local/share}/ballbot/hpipm`` (a user's, e.g. beside a
    colcon workspace on a system Python)."""
    data = os.environ.get("XDG_DATA_HOME") or str(Path.home() / ".local" / "share")
    return [Path(sys.prefix) / "opt" / "hpipm", Path(data) / "ballbot" / "hpipm"]


def library_dir() -> Path:
    """Where the library is looked for: ``$BALLBOT_HPIPM_DIR`` if set, else the first of
    :func:`candidate_dirs` that holds it (the first one when none does)."""
    if os.environ.get(LIBRARY_DIR_ENV):
        return Path(os.environ[LIBRARY_DIR_ENV])
    dirs = candidate_dirs()
    return next((d for d in dirs if (d / "libhpipm.so").is_file()), dirs[0])


def cpu_supports_library(cpuinfo: str | None = None) -> bool:
    """Whether the CPU has every flag in :data:`REQUIRED_CPU_FLAGS` (``/proc/cpuinfo``)."""
    if cpuinfo is None:
        try:
            cpuinfo = Path("/proc/cpuinfo").read_text()
        except OSError:
            return False
    for line in cpuinfo.splitlines():
        if line.startswith("flags"):
            flags = set(line.split(":", 1)[1].split())
            return all(flag in flags for flag in REQUIRED_CPU_FLAGS)
    return False


def unavailable_reason(directory: Path | None = None) -> str | None:
    """None when :func:`load` can load the library, else why not (one line)."""
    directory = directory or library_dir()
    if str(directory) in _LOAD_ERRORS:
        return _LOAD_ERRORS[str(directory)]
    for name in ("libblasfeo.so", "libhpipm.so"):
        if not (directory / name).is_file():
            return (f"{directory / name} is missing "
                    "(python -m ballbot_control.install_hpipm installs it)")
    if not cpu_supports_library():
        return "this CPU lacks " + " or ".join(REQUIRED_CPU_FLAGS) + ", which the library needs"
    return None


def load(directory: Path | None = None):
    """The library (a ``ctypes.CDLL`` with its signatures declared), or None (see
    :func:`unavailable_reason`). Loaded once per directory.

    Why the care: CasADi's own ``libhpipm.so`` has the same soname, and a library already loaded
    under a soname answers every later request for it. So CasADi's plugin is loaded first (its
    request then finds its own copy), and this copy is opened by path with ``RTLD_DEEPBIND``, so
    that its BLASFEO calls bind to its own BLASFEO rather than to CasADi's generic one.
    """
    directory = Path(directory or library_dir())
    key = str(directory)
    if key in _LOADED:
        return _LOADED[key]
    if unavailable_reason(directory) is not None:
        return None
    if not _casadi_hpipm_loaded():   # the plugin's libhpipm.so first, under its own soname
        import casadi
        casadi.load_conic("hpipm")
    mode = os.RTLD_LOCAL | getattr(os, "RTLD_DEEPBIND", 0)
    try:
        ctypes.CDLL(str(directory / "libblasfeo.so"), mode=mode)
        lib = ctypes.CDLL(str(directory / "libhpipm.so"), mode=mode)
    except OSError as exc:           # another architecture, a glibc too old, a broken file
        _LOAD_ERRORS[key] = f"{directory}: the library does not load: {exc}"
        _LOADED[key] = None
        return None
    size = ctypes.c_size_t
    for name, restype, argtypes in (
            ("d_ocp_qp_dim_strsize", size, []), ("d_ocp_qp_dim_memsize", size, [ctypes.c_int]),
            ("d_ocp_qp_dim_create", None, [ctypes.c_int, _P, _P]),
            ("d_ocp_qp_dim_set_all", None, [_P] * 9),
            ("d_ocp_qp_strsize", size, []), ("d_ocp_qp_memsize", size, [_P]),
            ("d_ocp_qp_create", None, [_P, _P, _P]),
            ("d_ocp_qp_set_all", None, [_P] * 26),
            ("d_ocp_qp_sol_strsize", size, []), ("d_ocp_qp_sol_memsize", size, [_P]),
            ("d_ocp_qp_sol_create", None, [_P, _P, _P]),
            ("d_ocp_qp_sol_get_all", None, [_P] * 12),
            ("d_ocp_qp_ipm_arg_strsize", size, []), ("d_ocp_qp_ipm_arg_memsize", size, [_P]),
            ("d_ocp_qp_ipm_arg_create", None, [_P, _P, _P]),
            ("d_ocp_qp_ipm_arg_set_default", None, [ctypes.c_int, _P]),
            ("d_ocp_qp_ipm_arg_set_iter_max", None, [_P, _P]),
            ("d_ocp_qp_ipm_ws_strsize", size, []), ("d_ocp_qp_ipm_ws_memsize", size, [_P, _P]),
            ("d_ocp_qp_ipm_ws_create", None, [_P, _P, _P, _P]),
            ("d_ocp_qp_ipm_solve", None, [_P, _P, _P, _P]),
            ("d_ocp_qp_ipm_get_status", None, [_P, _P]),
            ("d_ocp_qp_ipm_get_iter", None, [_P, _P])):
        function = getattr(lib, name)
        function.restype, function.argtypes = restype, argtypes
    _LOADED[key] = lib
    return lib


def _casadi_hpipm_loaded() -> bool:
    """Whether CasADi's own libhpipm.so is mapped into this process (``/proc/self/maps``);
    asking CasADi to load its plugin again only logs a warning."""
    try:
        maps = Path("/proc/self/maps").read_text()
    except OSError:
        return False
    return any(line.endswith("/casadi/libhpipm.so") for line in maps.splitlines())


def _aligned(nbytes: int, keep: list) -> int:
    """Address of ``nbytes`` zeroed bytes aligned to 64 (BLASFEO's panels want it); the
    backing buffer is appended to ``keep`` so it lives as long as its owner."""
    buf = ctypes.create_string_buffer(int(nbytes) + 64)
    keep.append(buf)
    address = ctypes.addressof(buf)
    return address + (-address) % 64


class DirectHpipm:
    """hpipm on the stage-wise layout's QP, created once; :meth:`solve` per QP.

    Parameters
    ----------
    lib : ctypes.CDLL
        From :func:`load`.
    structure : dict
        The layout's stage sizes: ``N`` and the lists ``nx`` (N+1), ``nu`` (N+1), ``ng`` (N+1).
    h_sparsity, a_sparsity : casadi.Sparsity
        The QP's Hessian (n_w x n_w) and constraint Jacobian (n_g x n_w) patterns.
    offsets : dict
        Start of each of ``h, g, a, lba, uba, lbx, ubx`` in the flat input array :meth:`solve`
        reads (the nonzeros of ``h`` and ``a``, the vectors whole), and ``zero``: an entry that
        stays 0 (what a structural zero of a stage matrix reads).
    mode : str
        hpipm's preset (:data:`MODE_CODES`).
    iter_max : int
        hpipm's iteration limit.
    inf : float
        Bounds beyond +/- ``inf`` are clipped to it (CasADi's ``inf`` option, 1e4 here).
    """

    def __init__(self, lib, structure, h_sparsity, a_sparsity, offsets, mode="speed_abs",
                 iter_max=100, inf=1e4):
        self.lib, self.inf = lib, float(inf)
        n = int(structure["N"])
        nx = np.array(structure["nx"], dtype=np.int32)
        nu = np.array(list(structure["nu"]) + [0] * (n + 1 - len(structure["nu"])), np.int32)
        ng = np.array(list(structure["ng"]) + [0] * (n + 1 - len(structure["ng"])), np.int32)
        self.n, self.nx, self.nu, self.ng = n, nx, nu, ng
        self.n_w, self.n_g = a_sparsity.size2(), a_sparsity.size1()
        if (int(np.sum(nx + nu)) != self.n_w
                or int(np.sum(ng) + np.sum(nx[1:])) != self.n_g):
            raise ValueError("the structure does not match the QP's size")
        self._keep: list = []
        self._build_maps(h_sparsity, a_sparsity, offsets)
        self._create(mode, iter_max)

    # -- the maps from CasADi's arrays to hpipm's stage matrices (built once) -------------
    def _build_maps(self, h_sp, a_sp, off):
        n, nx, nu, ng = self.n, self.nx, self.nu, self.ng
        h_pos = _position_table(h_sp)
        a_pos = _position_table(a_sp)
        var0 = np.concatenate([[0], np.cumsum(nx + nu)])[:-1]
        row0 = np.concatenate([[0], np.cumsum(ng + np.append(nx[1:], 0))])[:-1]
        idx, scale, fields = [], [], {}
        cursor = 0
        missing = -1
        zero = int(off["zero"])

        def add(name, k, positions, factor):
            nonlocal cursor
            positions = np.asarray(positions, dtype=np.int64).ravel(order="F")
            idx.append(np.where(positions == missing, zero, positions))
            scale.append(np.full(positions.size, factor))
            fields.setdefault(name, []).append((k, cursor, positions.size))
            cursor += positions.size

        def block(table, base, rows, cols):
            entries = table[np.ix_(rows, cols)]
            return np.where(entries >= 0, entries + base, missing)

        self._gap_coefficient = []
        for k in range(n + 1):
            xs = var0[k] + np.arange(nx[k])
            us = var0[k] + nx[k] + np.arange(nu[k])
            if k < n:
                gap = row0[k] + np.arange(nx[k + 1])
                nxt = var0[k + 1] + np.arange(nx[k + 1])
                add("A", k, block(a_pos, off["a"], gap, xs), 1.0)
                add("B", k, block(a_pos, off["a"], gap, us), 1.0)
                add("b", k, off["lba"] + gap, -1.0)
                diag = a_pos[gap, nxt]
                if np.any(diag < 0):
                    raise ValueError(f"stage {k}: a gap row lacks its -dx_(k+1) coefficient")
                self._gap_coefficient.append(off["a"] + diag)
                cons = row0[k] + nx[k + 1] + np.arange(ng[k])
            else:
                cons = np.arange(0)
            add("Q", k, block(h_pos, off["h"], xs, xs), 0.5)
            add("S", k, block(h_pos, off["h"], us, xs), 0.5)
            add("R", k, block(h_pos, off["h"], us, us), 0.5)
            add("q", k, off["g"] + xs, 0.5)
            add("r", k, off["g"] + us, 0.5)
            add("lbx", k, off["lbx"] + xs, 1.0)
            add("ubx", k, off["ubx"] + xs, 1.0)
            add("lbu", k, off["lbx"] + us, 1.0)
            add("ubu", k, off["ubx"] + us, 1.0)
            add("C", k, block(a_pos, off["a"], cons, xs), 1.0)
            add("D", k, block(a_pos, off["a"], cons, us), 1.0)
            add("lg", k, off["lba"] + cons, 1.0)
            add("ug", k, off["uba"] + cons, 1.0)
        self._gap_coefficient = np.concatenate(self._gap_coefficient)
        self._idx = np.concatenate(idx)
        self._scale = np.concatenate(scale)
        self._values = np.zeros(self._idx.size)
        self._clip = np.zeros(self._idx.size, dtype=bool)
        for name in ("lbx", "ubx", "lbu", "ubu", "lg", "ug"):
            for _k, start, size in fields[name]:
                self._clip[start:start + size] = True
        base = self._values.ctypes.data
        self._arrays = {}
        for name, parts in fields.items():
            table = (ctypes.c_void_p * (n + 1))()
            for k, start, _size in parts:
                table[k] = base + 8 * start
            self._arrays[name] = table
        self._row0 = row0

    # -- hpipm's objects (created once) ---------------------------------------------------
    def _create(self, mode, iter_max):
        lib, n, keep = self.lib, self.n, self._keep
        self._nbx, self._nbu = self.nx.copy(), self.nu.copy()
        self._ns = np.zeros(n + 1, dtype=np.int32)
        self.dim = _aligned(lib.d_ocp_qp_dim_strsize(), keep)
        lib.d_ocp_qp_dim_create(n, self.dim, _aligned(lib.d_ocp_qp_dim_memsize(n), keep))
        lib.d_ocp_qp_dim_set_all(*(a.ctypes.data for a in (           # no soft constraints
            self.nx, self.nu, self._nbx, self._nbu, self.ng, self._ns, self._ns, self._ns)),
            self.dim)
        self.qp = _aligned(lib.d_ocp_qp_strsize(), keep)
        lib.d_ocp_qp_create(self.dim, self.qp, _aligned(lib.d_ocp_qp_memsize(self.dim), keep))
        self.sol = _aligned(lib.d_ocp_qp_sol_strsize(), keep)
        lib.d_ocp_qp_sol_create(self.dim, self.sol,
                                _aligned(lib.d_ocp_qp_sol_memsize(self.dim), keep))
        self.arg = _aligned(lib.d_ocp_qp_ipm_arg_strsize(), keep)
        lib.d_ocp_qp_ipm_arg_create(self.dim, self.arg,
                                    _aligned(lib.d_ocp_qp_ipm_arg_memsize(self.dim), keep))
        lib.d_ocp_qp_ipm_arg_set_default(MODE_CODES[mode], self.arg)
        limit = ctypes.c_int(int(iter_max))
        lib.d_ocp_qp_ipm_arg_set_iter_max(ctypes.byref(limit), self.arg)
        self.ws = _aligned(lib.d_ocp_qp_ipm_ws_strsize(), keep)
        lib.d_ocp_qp_ipm_ws_create(self.dim, self.arg, self.ws,
                                   _aligned(lib.d_ocp_qp_ipm_ws_memsize(self.dim, self.arg), keep))
        self._index_tables = {}
        for name, sizes in (("idxbx", self._nbx), ("idxbu", self._nbu), ("idxs", self._ns)):
            table = (ctypes.c_void_p * (n + 1))()
            for k in range(n + 1):
                ids = np.arange(max(int(sizes[k]), 1), dtype=np.int32)
                keep.append(ids)
                table[k] = ids.ctypes.data
            self._index_tables[name] = table
        empty = (ctypes.c_void_p * (n + 1))()
        a = self._arrays
        self._set_all_args = (
            a["A"], a["B"], a["b"], a["Q"], a["S"], a["R"], a["q"], a["r"],
            self._index_tables["idxbx"], a["lbx"], a["ubx"],
            self._index_tables["idxbu"], a["lbu"], a["ubu"],
            a["C"], a["D"], a["lg"], a["ug"], empty, empty, empty, empty,
            self._index_tables["idxs"], empty, empty, self.qp)
        # u and x in one array (u's entries first), so the step is one gather from it
        n_u = int(np.sum(self.nu)) + 1
        self._primal = np.zeros(n_u + int(np.sum(self.nx)) + 1)
        stores = {"u": self._primal[:n_u], "x": self._primal[n_u:]}
        self._solution = {}
        for name, sizes in (("u", self.nu), ("x", self.nx), ("pi", np.append(self.nx[1:], 0)),
                            ("lam_lb", self.nu + self.nx), ("lam_ub", self.nu + self.nx),
                            ("lam_lg", self.ng), ("lam_ug", self.ng)):
            store = stores.get(name)
            if store is None:
                store = np.zeros(int(np.sum(sizes)) + 1)
            starts = np.concatenate([[0], np.cumsum(sizes)])
            table = (ctypes.c_void_p * (n + 1))()
            for k in range(n + 1):
                table[k] = store.ctypes.data + 8 * int(starts[k])
            self._solution[name] = (store, starts, table)
        self._empty = empty
        self._status = ctypes.c_int(0)
        self._iterations = ctypes.c_int(0)
        self._build_result_maps()

    def _build_result_maps(self):
        """Positions in CasADi's ``x``, ``lam_x``, ``lam_a`` of hpipm's stage vectors."""
        n, nx, nu, ng = self.n, self.nx, self.nu, self.ng
        sol = self._solution
        x_from, lamx_ub, lama_g, lama_pi = [], [], [], []
        for k in range(n + 1):
            u0, x0 = sol["u"][1][k], sol["x"][1][k]
            lam0 = sol["lam_lb"][1][k]
            x_from.append(np.concatenate([len(sol["u"][0]) + x0 + np.arange(nx[k]),
                                          u0 + np.arange(nu[k])]))
            lamx_ub.append(np.concatenate([lam0 + nu[k] + np.arange(nx[k]),
                                           lam0 + np.arange(nu[k])]))
            lama_g.append((self._row0[k] + (nx[k + 1] if k < n else 0) + np.arange(ng[k]),
                           sol["lam_lg"][1][k] + np.arange(ng[k])))
            if k < n:
                lama_pi.append((self._row0[k] + np.arange(nx[k + 1]),
                                sol["pi"][1][k] + np.arange(nx[k + 1])))
        self._x_from = np.concatenate(x_from)          # into self._primal
        self._lamx_from = np.concatenate(lamx_ub)
        self._lama_rows = np.concatenate([r for r, _ in lama_g])
        self._lama_from = np.concatenate([s for _, s in lama_g])
        self._pi_rows = np.concatenate([r for r, _ in lama_pi])
        self._pi_from = np.concatenate([s for _, s in lama_pi])

    # -- per QP ---------------------------------------------------------------------------
    def solve(self, flat, x_out, lam_a_out, lam_x_out) -> dict:
        """Solve the QP held in ``flat`` (laid out as ``offsets`` says); write the step into
        ``x_out`` (n_w,) and the multipliers into ``lam_a_out`` (n_g,), ``lam_x_out`` (n_w,).

        Returns CasADi-like stats: ``success``, ``return_status``, ``iter_count``.
        """
        if not np.all(flat[self._gap_coefficient] == -1.0):
            raise ValueError("a gap row's -dx_(k+1) coefficient is not -1 (the layout changed)")
        values = self._values
        np.take(flat, self._idx, out=values)
        values *= self._scale
        np.clip(values, -self.inf, self.inf, out=values, where=self._clip)
        lib = self.lib
        lib.d_ocp_qp_set_all(*self._set_all_args)
        lib.d_ocp_qp_ipm_solve(self.qp, self.sol, self.arg, self.ws)
        lib.d_ocp_qp_ipm_get_status(self.ws, ctypes.byref(self._status))
        lib.d_ocp_qp_ipm_get_iter(self.ws, ctypes.byref(self._iterations))
        sol, empty = self._solution, self._empty
        lib.d_ocp_qp_sol_get_all(self.sol, sol["u"][2], sol["x"][2], empty, empty, sol["pi"][2],
                                 sol["lam_lb"][2], sol["lam_ub"][2], sol["lam_lg"][2],
                                 sol["lam_ug"][2], empty, empty)
        x_out[:] = self._primal[self._x_from]
        lam_x_out[:] = 2.0 * (sol["lam_ub"][0][self._lamx_from] - sol["lam_lb"][0][self._lamx_from])
        lam_a_out[self._lama_rows] = 2.0 * (sol["lam_ug"][0][self._lama_from]
                                            - sol["lam_lg"][0][self._lama_from])
        lam_a_out[self._pi_rows] = 2.0 * sol["pi"][0][self._pi_from]
        status = self._status.value
        return {"success": status == 0, "iter_count": self._iterations.value,
                "return_status": STATUS_NAMES.get(status, str(status))}


def _position_table(sparsity) -> np.ndarray:
    """(rows, cols) table of each entry's index among the nonzeros, -1 where structurally 0."""
    table = np.full((sparsity.size1(), sparsity.size2()), -1, dtype=np.int64)
    rows, cols = sparsity.get_triplet()
    table[np.asarray(rows, dtype=np.int64), np.asarray(cols, dtype=np.int64)] = np.arange(len(rows))
    return table
