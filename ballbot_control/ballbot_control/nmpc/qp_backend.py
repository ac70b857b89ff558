"""The QP backend of the real-time iterations: one CasADi conic plugin, configured for a layout.

Pure (CasADi). :class:`QpBackend` owns the solver objects; the QP's *layout* (variable and row
order, sparsity, Hessian, structure) is the other half (:mod:`~ballbot_control.nmpc.rti` for
the dense layout, :mod:`~ballbot_control.nmpc.rti_staged` for the stage-wise one). Any plugin
solves any layout; ``hpipm`` needs the stage-wise one, because it reads the stage structure
from its options.

Plugin settings, and why:

* ``hpipm``: the structure (``N``, ``nx``, ``nu``, ``ng`` per stage) from the layout; CasADi's
  stand-in for infinity lowered from 1e8 to 1e4 (far above any tilt [rad], torque [N m] or
  slack here): with 1e8 the one-sided rows left hpipm at its iteration limit, with 1e4 it
  converges in about 7 iterations; ``mode`` from ``NmpcConfig.hpipm_mode``, ``speed_abs`` by
  default (step medians on ``paper_moving``: speed_abs 2.49, speed 2.55, balance 2.79 ms, with
  the same clearance, tilt and final error to 4 digits; on the current problem the QP is
  9-25 % faster than with ``speed``, docs/PERFORMANCE.md). A QP that hpipm fails is solved again by piqp on the same layout from zero
  multipliers, and counted (:attr:`QpBackend.backup_solves`, in the node's diagnostics).
* ``piqp``: quiet, at most 100 iterations. ``osqp``: tight tolerances, polishing, warm
  starts. ``qpoases``: sparse, quiet. Any other plugin: CasADi's defaults.
"""

from __future__ import annotations

import casadi
import numpy as np

from ballbot_control.nmpc import hpipm_direct
from ballbot_msgs_py.codegen_cache import point_buffer

#: Plugins that need the stage-wise layout (they read its stage structure).
STAGE_WISE_PLUGINS = ("hpipm",)
#: The plugin that answers a QP a stage-wise plugin fails.
BACKUP_PLUGIN = "piqp"


def plugin_options(plugin: str, structure: dict | None, hpipm_mode: str = "speed_abs") -> dict:
    """Options of CasADi conic ``plugin`` for a layout with ``structure`` (None: unstructured);
    ``hpipm_mode`` is hpipm's preset (``NmpcConfig.hpipm_mode``)."""
    opts: dict = {"error_on_fail": False}
    if plugin == "osqp":
        opts["osqp"] = {"verbose": False, "eps_abs": 1e-6, "eps_rel": 1e-6,
                        "max_iter": 4000, "polish": True}
        opts["warm_start_primal"] = True
        opts["warm_start_dual"] = True
    elif plugin == "qpoases":
        opts.update({"printLevel": "none", "sparse": True})
    elif plugin == "piqp":
        opts["piqp"] = {"verbose": False, "max_iter": 100}
    elif plugin == "hpipm":
        if structure is None:
            raise ValueError("hpipm needs the stage-wise QP layout")
        opts.update(structure)
        opts["inf"] = 1e4
        opts["hpipm"] = {"iter_max": 100, "mode": hpipm_mode}
    return opts


class QpBackend:
    """A conic plugin (and, for a stage-wise plugin, its piqp backup) for one QP layout.

    Parameters
    ----------
    plugin : str
        CasADi conic plugin name (``hpipm``, ``piqp``, ``osqp``, ``qpoases``, ...).
    layout
        The QP layout: ``hessian`` (casadi.DM), ``a_sparsity`` (casadi.Sparsity), ``n_g``,
        ``n_w`` and ``structure`` (dict of the stage structure, or None).
    hpipm_mode : str
        hpipm's preset (``speed_abs``, ``speed``, ``balance``, ``robust``).
    hpipm_binding : str
        How :class:`BufferedQp` calls hpipm: ``direct`` (:mod:`~ballbot_control.nmpc.hpipm_direct`;
        an error if that library cannot be loaded), ``casadi`` (CasADi's plugin) or ``auto``
        (direct where it loads, else CasADi's). Plain calls (:meth:`solve`) always use the plugin.
    """

    def __init__(self, plugin: str, layout, hpipm_mode: str = "speed_abs",
                 hpipm_binding: str = "auto"):
        self.plugin = plugin
        self.hpipm_mode = hpipm_mode
        self.n_g, self.n_w = layout.n_g, layout.n_w
        pattern = {"h": layout.hessian.sparsity(), "a": layout.a_sparsity}
        structure = layout.structure if plugin in STAGE_WISE_PLUGINS else None
        self.qp = casadi.conic("nmpc_qp", plugin, pattern,
                               plugin_options(plugin, structure, hpipm_mode))
        self.backup_qp = None
        if plugin in STAGE_WISE_PLUGINS:
            self.backup_qp = casadi.conic("nmpc_qp_backup", BACKUP_PLUGIN, pattern,
                                          plugin_options(BACKUP_PLUGIN, None))
        #: QPs the backup solved because the plugin failed
        self.backup_solves = 0
        #: the directly called hpipm library (None: CasADi's plugin)
        self.direct_library = None
        if plugin == "hpipm" and hpipm_binding != "casadi":
            self.direct_library = hpipm_direct.load()
            if self.direct_library is None and hpipm_binding == "direct":
                raise ValueError("hpipm_binding 'direct': " + hpipm_direct.unavailable_reason())
        #: which binding the buffered calls use: "direct", "casadi" or the plugin's name
        self.binding = "direct" if self.direct_library is not None else (
            "casadi" if plugin == "hpipm" else plugin)

    def solve(self, args: dict):
        """One QP (``h, g, a, lba, uba, lbx, ubx, x0, lam_a0, lam_x0``); returns (solution, stats)."""
        sol = self.qp(**args)
        stats = self.qp.stats()
        if self.backup_qp is not None and (
                not stats.get("success", False) or not np.isfinite(np.asarray(sol["x"])).all()):
            self.backup_solves += 1
            args = dict(args, lam_a0=np.zeros(self.n_g), lam_x0=np.zeros(self.n_w))
            sol = self.backup_qp(**args)
            stats = self.backup_qp.stats()
        return sol, stats


class BufferedQp:
    """The QP called on preallocated memory: one compiled data call, then the plugin, no copies.

    ``qp_function(w, p) -> (a, g, lba, uba, lbx, ubx)`` (a layout's QP data, in the QP's order;
    ``a`` the constraint Jacobian's nonzeros) writes straight into the plugin's input arrays
    through CasADi's ``Function.buffer()``; the plugin reads them and writes ``x``, ``lam_a``,
    ``lam_x`` into arrays of its own. The Hessian's nonzeros and the zero primal start are set
    once. Against a plain call this skips the per-call conversion of every argument to a
    ``DM`` (and the sparsity projection of ``a``) and of every result back to numpy.

    Parameters
    ----------
    backend : QpBackend
        Its plugin is called through the buffer; its backup (if any) by a plain call when the
        plugin fails, as :meth:`QpBackend.solve` does.
    layout
        ``hessian`` (casadi.DM), ``n_w``, ``n_g``.
    qp_function : casadi.Function
        ``(w (nw,), p) -> (a, g, lba, uba, lbx, ubx)``.
    """

    _DATA = ("a", "g", "lba", "uba", "lbx", "ubx")

    def __init__(self, backend: QpBackend, layout, qp_function: casadi.Function):
        self.backend = backend
        qp = backend.qp
        # every input is a view of one array (plus a last entry that stays 0), so that the
        # direct hpipm call gathers its stage matrices from it in one numpy.take
        sizes = [qp.nnz_in(name) for name in qp.name_in()]
        starts = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
        self.flat = np.zeros(int(starts[-1]) + 1)
        self.args = {name: self.flat[starts[i]:starts[i + 1]]
                     for i, name in enumerate(qp.name_in())}
        self.results = {name: np.zeros(qp.nnz_out(name)) for name in qp.name_out()}
        self.args["h"][:] = np.asarray(layout.hessian.nonzeros(), dtype=float)
        self._qp_buffer, self._qp_eval = qp.buffer()
        self._qp_args = [memoryview(self.args[name]) for name in qp.name_in()]
        self._qp_results = [memoryview(self.results[name]) for name in qp.name_out()]
        if [qp_function.nnz_out(i) for i in range(6)] != [self.args[k].size for k in self._DATA]:
            raise ValueError("qp_function's outputs do not match the QP's inputs")
        self.w = np.zeros(qp_function.nnz_in(0))
        self.p = np.zeros(qp_function.nnz_in(1))
        self._data_buffer, self._data_eval = qp_function.buffer()
        self._data_args = [memoryview(self.w), memoryview(self.p)]
        self._data_results = [memoryview(self.args[name]) for name in self._DATA]
        self.direct = None
        if backend.direct_library is not None:
            offsets = {name: int(starts[i]) for i, name in enumerate(qp.name_in())}
            offsets["zero"] = int(starts[-1])
            self.direct = hpipm_direct.DirectHpipm(
                backend.direct_library, layout.structure, qp.sparsity_in("h"),
                qp.sparsity_in("a"), offsets, backend.hpipm_mode)

    def set_parameters(self, p: np.ndarray) -> None:
        """The parameter vector of the following :meth:`solve` calls."""
        self.p[:] = p

    def warm_start(self, lam_a: np.ndarray, lam_x: np.ndarray) -> None:
        """Multipliers the next QP starts from (the QP's order)."""
        self.args["lam_a0"][:] = lam_a
        self.args["lam_x0"][:] = lam_x

    def solve(self, w: np.ndarray):
        """The QP at the iterate ``w``: ``(x, lam_a, lam_x, stats)``.

        The arrays are the buffers' own, overwritten by the next call.
        """
        self.prepare(w)
        return self.feedback()

    def prepare(self, w: np.ndarray) -> None:
        """The QP's data at the iterate ``w`` (the compiled data call), into the QP's inputs."""
        self.w[:] = w
        point_buffer(self._data_buffer, self._data_args, self._data_results)
        self._data_eval()

    def feedback(self, fixed_bounds: slice | None = None, fixed_value=None):
        """The QP on the prepared data, ``(x, lam_a, lam_x, stats)`` as :meth:`solve`.

        ``fixed_value`` replaces both bounds ``lbx[fixed_bounds]`` and ``ubx[fixed_bounds]``
        first: the initial-state step ``x0 - x_0`` of a problem prepared before ``x0`` was known
        (the real-time iteration's feedback phase).
        """
        if fixed_bounds is not None:
            self.args["lbx"][fixed_bounds] = fixed_value
            self.args["ubx"][fixed_bounds] = fixed_value
        if self.direct is not None:
            stats = self.direct.solve(self.flat, self.results["x"], self.results["lam_a"],
                                      self.results["lam_x"])
        else:
            point_buffer(self._qp_buffer, self._qp_args, self._qp_results)
            self._qp_eval()
            stats = self._qp_buffer.stats()
        x = self.results["x"]
        if self.backend.backup_qp is not None and (
                not stats.get("success", False) or not np.isfinite(x).all()):
            self.backend.backup_solves += 1
            qp = self.backend.qp
            args = {k: self.args[k] for k in ("g", "lba", "uba", "lbx", "ubx", "x0")}
            args.update(h=casadi.DM(qp.sparsity_in("h"), self.args["h"]),
                        a=casadi.DM(qp.sparsity_in("a"), self.args["a"]),
                        lam_a0=np.zeros(self.backend.n_g), lam_x0=np.zeros(self.backend.n_w))
            sol = self.backend.backup_qp(**args)
            stats = self.backend.backup_qp.stats()
            return (np.asarray(sol["x"]).ravel(), np.asarray(sol["lam_a"]).ravel(),
                    np.asarray(sol["lam_x"]).ravel(), stats)
        return x, self.results["lam_a"], self.results["lam_x"], stats
