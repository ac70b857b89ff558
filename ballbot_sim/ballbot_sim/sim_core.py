"""The simulator's pure core: configuration, the integer-nanosecond time grid, stepping, saturation.

No rclpy here. :class:`SimConfig` is the validated configuration of ``sim_node``;
:class:`SimCore` holds the state of every hosted plant and advances it one measurement period at a
time with a batched RK4 CasADi Function (``dynamics.parametric_integrator``, the plant an input
of it), so a lockstep run depends only on the stamped commands it is given.

Time grid
---------
All instants are integer nanoseconds. The integration, measurement, control, ground-truth and
diagnostics periods are ``1e9 / rate`` and must be whole nanoseconds; each period must be a
multiple of the one below it (integration | measurement | control, ground truth and diagnostics),
so every control instant is a measurement instant and every step lands exactly on the grid.

Torques
-------
A command is saturated element-wise to ``[-torque_limit, torque_limit]`` and held (zero-order)
over the following control period (lockstep) or until the next valid command (real time; it takes
effect at the next measurement instant). The sim never substitutes a torque of its own: a stale
command is held, because keeping balance is the controller's job.

Several plants
--------------
``robot_namespaces`` lists one namespace per plant (``[""]``: one plant, topics in the node's own
namespace). ``initial_states`` is empty (every plant starts at ``initial_state``) or holds 5 values
per plant, flattened in the order of ``robot_namespaces``. All plants share one clock; in lockstep
the sim waits for the command of every plant before it advances.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

import numpy as np

from ballbot_msgs_py.codegen_cache import BufferedCall
from ballbot_msgs_py.config import require
from ballbot_msgs_py.stamps import NS_PER_S
from ballbot_msgs_py.param_specs import ParamDoc, describe
from ballbot_sim.dynamics import ModelParams, parametric_integrator, plant_vector

MODES = ("lockstep", "realtime")
DISTURBANCES = ("paper", "none")
_NAMESPACE_RE = re.compile(r"^/?([A-Za-z][A-Za-z0-9_]*)(/[A-Za-z][A-Za-z0-9_]*)*$")


def period_ns(rate_hz: float, name: str) -> int:
    """``1e9 / rate_hz`` as an exact integer number of nanoseconds, else ConfigError on ``name``."""
    require(rate_hz > 0, name, f"must be > 0 Hz, got {rate_hz!r}")
    exact = NS_PER_S / rate_hz
    period = round(exact)
    require(period >= 1 and abs(exact - period) < 1e-6, name,
            f"{rate_hz!r} Hz does not give a whole number of nanoseconds per period")
    return period


@dataclass(frozen=True)
class SimConfig:
    """Configuration of ``sim_node`` (``config/sim_node.yaml``; model under ``model.``).

    Rates in Hz, times in seconds (sim time unless marked wall), torques in N m, initial states
    in [m, m, rad, rad, rad] with zero initial velocity.
    """

    integration_rate: float = 1000.0
    measurement_rate: float = 200.0
    control_rate: float = 50.0
    clock_rate: float = 100.0
    ground_truth_rate: float = 100.0
    diagnostics_rate: float = 1.0
    mode: str = "lockstep"
    torque_limit: float = 10.0
    disturbance: str = "paper"
    initial_state: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)
    initial_states: tuple[float, ...] = ()
    robot_namespaces: tuple[str, ...] = ("",)
    duration: float = 0.0
    resend_timeout: float = 0.1
    start_timeout: float = 0.0
    first_command_timeout: float = 0.0
    min_ground_truth_subscribers: int = 0
    min_clock_subscribers: int = 0
    min_measurement_subscribers: int = 1
    compile: bool = True
    scenario_file: str = ""
    model: ModelParams = field(default_factory=ModelParams)

    def __post_init__(self) -> None:
        dt = period_ns(self.integration_rate, "integration_rate")
        meas = period_ns(self.measurement_rate, "measurement_rate")
        ctrl = period_ns(self.control_rate, "control_rate")
        gt = period_ns(self.ground_truth_rate, "ground_truth_rate")
        diag = period_ns(self.diagnostics_rate, "diagnostics_rate")
        clock = period_ns(self.clock_rate, "clock_rate")
        require(meas % dt == 0, "measurement_rate",
                f"period {meas} ns is not a multiple of the integration period {dt} ns")
        for name, p in (("control_rate", ctrl), ("clock_rate", clock),
                        ("ground_truth_rate", gt), ("diagnostics_rate", diag)):
            require(p % meas == 0, name,
                    f"period {p} ns is not a multiple of the measurement period {meas} ns")
        # every control instant is a /clock tick: sim-time nodes (obstacles, NMPC) act on them
        require(ctrl % clock == 0, "clock_rate",
                f"period {clock} ns does not divide the control period {ctrl} ns")
        require(self.mode in MODES, "mode", f"must be one of {MODES}, got {self.mode!r}")
        require(self.disturbance in DISTURBANCES, "disturbance",
                f"must be one of {DISTURBANCES}, got {self.disturbance!r}")
        require(self.torque_limit > 0, "torque_limit", f"must be > 0, got {self.torque_limit!r}")
        require(len(self.initial_state) == 5, "initial_state",
                f"expected 5 values, got {len(self.initial_state)}")
        require(len(self.robot_namespaces) >= 1, "robot_namespaces", "needs at least one entry")
        require(len(set(self.robot_namespaces)) == len(self.robot_namespaces),
                "robot_namespaces", "entries must be unique")
        for ns in self.robot_namespaces:
            require(ns == "" or bool(_NAMESPACE_RE.match(ns)), "robot_namespaces",
                    f"{ns!r} is not a valid namespace")
        require(len(self.robot_namespaces) == 1 or "" not in self.robot_namespaces,
                "robot_namespaces", "'' is only allowed as the single entry")
        n = len(self.robot_namespaces)
        require(len(self.initial_states) in (0, 5 * n), "initial_states",
                f"expected 0 or {5 * n} values (5 per robot), got {len(self.initial_states)}")
        require(self.duration >= 0, "duration", f"must be >= 0, got {self.duration!r}")
        end = round(self.duration * NS_PER_S)
        require(end % ctrl == 0, "duration",
                f"{self.duration!r} s is not a whole number of control periods")
        require(self.resend_timeout > 0, "resend_timeout",
                f"must be > 0 wall seconds, got {self.resend_timeout!r}")
        require(self.min_ground_truth_subscribers >= 0, "min_ground_truth_subscribers",
                f"must be >= 0, got {self.min_ground_truth_subscribers!r}")
        require(self.min_clock_subscribers >= 0, "min_clock_subscribers",
                f"must be >= 0, got {self.min_clock_subscribers!r}")
        require(self.min_measurement_subscribers >= 1, "min_measurement_subscribers",
                f"must be >= 1 (the plant's ESO), got {self.min_measurement_subscribers!r}")
        require(self.first_command_timeout >= 0, "first_command_timeout",
                f"must be >= 0 wall seconds (0 = start at once), got "
                f"{self.first_command_timeout!r}")
        require(self.start_timeout >= 0, "start_timeout",
                f"must be >= 0 wall seconds (0 = wait forever), got {self.start_timeout!r}")

    # ---- derived grid ---------------------------------------------------------------------------
    @property
    def integration_period_ns(self) -> int:
        return period_ns(self.integration_rate, "integration_rate")

    @property
    def measurement_period_ns(self) -> int:
        return period_ns(self.measurement_rate, "measurement_rate")

    @property
    def control_period_ns(self) -> int:
        return period_ns(self.control_rate, "control_rate")

    @property
    def clock_period_ns(self) -> int:
        return period_ns(self.clock_rate, "clock_rate")

    @property
    def ground_truth_period_ns(self) -> int:
        return period_ns(self.ground_truth_rate, "ground_truth_rate")

    @property
    def diagnostics_period_ns(self) -> int:
        return period_ns(self.diagnostics_rate, "diagnostics_rate")

    @property
    def end_ns(self) -> int:
        """Sim time at which the run ends [ns]; 0 = never."""
        return round(self.duration * NS_PER_S)

    def initial_states_array(self) -> np.ndarray:
        """Initial states of all robots, (n_robots, 10), zero velocities."""
        n = len(self.robot_namespaces)
        q0 = (np.array(self.initial_states, dtype=float).reshape(n, 5) if self.initial_states
              else np.tile(np.array(self.initial_state, dtype=float), (n, 1)))
        return np.hstack([q0, np.zeros((n, 5))])


describe(SimConfig, {
    "integration_rate": ParamDoc("RK4 integration rate; a whole number of ns per step",
                                 "Hz", "(0, inf)"),
    "measurement_rate": ParamDoc("rate of ballbot/measurement (shared by sim and ESO, in "
                                 "model.yaml); a multiple of the integration period", "Hz",
                                 "(0, inf)"),
    "control_rate": ParamDoc("control grid (shared by sim, ESO and NMPC, in model.yaml); "
                             "lockstep waits for the command of each instant", "Hz", "(0, inf)"),
    "clock_rate": ParamDoc("rate of /clock; its period must divide the control period", "Hz",
                           "(0, inf)"),
    "ground_truth_rate": ParamDoc("rate of ballbot/ground_truth/{odom,state}", "Hz", "(0, inf)"),
    "diagnostics_rate": ParamDoc("rate of /diagnostics, sim time", "Hz", "(0, inf)"),
    "mode": ParamDoc("lockstep (waits for every command: reproducible) or realtime (wall-clock "
                     "paced)"),
    "torque_limit": ParamDoc("saturation of each wheel torque in the plant (shared by sim and "
                             "ESO, in model.yaml)", "N m", "(0, inf)"),
    "disturbance": ParamDoc("paper: D(t) of eq. (26); none: no disturbance"),
    "initial_state": ParamDoc("q0 = [x, y, phi_x, phi_y, phi_z] at t = 0, zero velocity",
                              "m, m, rad, rad, rad"),
    "initial_states": ParamDoc("several plants: 5 values per entry of robot_namespaces, "
                               "flattened; [] = every plant at initial_state",
                               "m, m, rad, rad, rad"),
    "robot_namespaces": ParamDoc("one plant per namespace; [\"\"] = one plant in the node's own "
                                 "namespace"),
    "duration": ParamDoc("sim time at which the run ends; 0 = run until stopped", "s",
                         "[0, inf)"),
    "resend_timeout": ParamDoc("lockstep: re-send the measurement when no command came within "
                               "this", "wall s", "(0, inf)"),
    "start_timeout": ParamDoc("give up when the peers are not there after this; 0 = wait "
                              "forever", "wall s", "[0, inf)"),
    "first_command_timeout": ParamDoc("realtime: hold t = 0 (re-sending its measurement) until "
                                      "every plant's controller has answered it, and fail after "
                                      "this long; 0 = start the clock at once", "wall s",
                                      "[0, inf)"),
    "min_ground_truth_subscribers": ParamDoc("wait for this many ground_truth/state "
                                             "subscribers before t = 0", "", "[0, inf)"),
    "min_clock_subscribers": ParamDoc("wait for this many /clock subscribers before t = 0", "",
                                      "[0, inf)"),
    "min_measurement_subscribers": ParamDoc("wait for this many subscribers of each plant's "
                                            "measurement before t = 0", "", "[1, inf)"),
    "compile": ParamDoc("compile the RK4 integrator to C (cached)"),
    "scenario_file": ParamDoc("scenario YAML whose initial state(s), robot namespaces and "
                              "disturbance replace the defaults; explicit parameters still win; "
                              "\"\" = none"),
})


def saturate(u: np.ndarray, limit: float) -> tuple[np.ndarray, bool]:
    """Clip each torque to ``[-limit, limit]`` [N m]; return (clipped (3,), whether any was)."""
    clipped = np.clip(u, -limit, limit)
    return clipped, bool(np.any(clipped != u))


class SimCore:
    """State, clock and counters of every hosted plant, advanced on the integer-ns grid.

    Parameters
    ----------
    config : SimConfig
    integrator : callable, optional
        ``F(x (10,), u (3,), t0 [s]) -> x`` over one measurement period; default: the model's
        batched RK4 (``dynamics.parametric_integrator``), compiled to C when ``config.compile``.
    """

    def __init__(self, config: SimConfig, integrators=None):
        self.config = config
        self.n_robots = len(config.robot_namespaces)
        self.dt_ns = config.integration_period_ns
        self.meas_ns = config.measurement_period_ns
        self.ctrl_ns = config.control_period_ns
        self.gt_ns = config.ground_truth_period_ns
        self.clock_ns = config.clock_period_ns
        self.diag_ns = config.diagnostics_period_ns
        self.steps_per_measurement = self.meas_ns // self.dt_ns
        self.measurements_per_control = self.ctrl_ns // self.meas_ns
        self._f_meas, self._f_ctrl = (make_integrators(config) if integrators is None
                                      else integrators)
        self.x = config.initial_states_array()
        #: torque in force over the current interval (saturated), (n_robots, 3)
        self.u = np.zeros((self.n_robots, 3))
        self.t_ns = 0
        self.steps = 0
        self.saturations = np.zeros(self.n_robots, dtype=np.int64)
        offsets = np.arange(self.measurements_per_control) * self.meas_ns
        self._offsets_ns = offsets

    def warm(self, lockstep: bool = True) -> None:
        """Build (compile) the integrator the given mode uses, before the run starts."""
        fn = self._f_ctrl if lockstep else self._f_meas
        if hasattr(fn, "warm"):
            fn.warm()

    def apply(self, robot: int, u_cmd: np.ndarray) -> np.ndarray:
        """Saturate ``u_cmd`` and hold it for ``robot`` from now on; return the applied torque."""
        u, clipped = saturate(np.asarray(u_cmd, dtype=float), self.config.torque_limit)
        if clipped:
            self.saturations[robot] += 1
        self.u[robot] = u
        return u

    def advance(self) -> int:
        """Integrate every plant over one measurement period; return the new time [ns]."""
        t0 = self.t_ns / NS_PER_S
        for i in range(self.n_robots):
            self.x[i] = np.asarray(self._f_meas(self.x[i], self.u[i], t0)).ravel()
        self.t_ns += self.meas_ns
        self.steps += self.steps_per_measurement
        return self.t_ns

    def advance_control_period(self) -> tuple[np.ndarray, np.ndarray]:
        """Integrate every plant over one control period in one call per plant.

        Returns
        -------
        times_ns : (n,) int64
            The measurement instants passed, ``t + meas, ..., t + ctrl`` [ns].
        states : (n, n_robots, 10)
            The states at those instants; ``self.x`` becomes the last.
        """
        n = self.measurements_per_control
        t0 = (self.t_ns + self._offsets_ns) / NS_PER_S  # same float as advance() computes
        states = np.empty((n, self.n_robots, 10))
        for i in range(self.n_robots):
            traj = np.asarray(self._f_ctrl(self.x[i], np.tile(self.u[i][:, None], (1, n)),
                                           t0[None, :]))
            states[:, i, :] = traj.T
        self.x = states[-1].copy()
        times = self.t_ns + self._offsets_ns + self.meas_ns
        self.t_ns += self.ctrl_ns
        self.steps += n * self.steps_per_measurement
        return times, states

    def finite(self) -> bool:
        """Whether every plant's state is finite."""
        return bool(np.isfinite(self.x).all())

    def is_control_instant(self, t_ns: int) -> bool:
        return t_ns % self.ctrl_ns == 0

    def is_clock_instant(self, t_ns: int) -> bool:
        return t_ns % self.clock_ns == 0

    def is_ground_truth_instant(self, t_ns: int) -> bool:
        return t_ns % self.gt_ns == 0

    def is_diagnostics_instant(self, t_ns: int) -> bool:
        return t_ns % self.diag_ns == 0

    def finished(self) -> bool:
        """Whether the configured duration has been reached (never when duration = 0)."""
        return self.config.end_ns > 0 and self.t_ns >= self.config.end_ns

    def tilt_deg(self) -> np.ndarray:
        """Tilt of each body from the vertical [deg], (n_robots,): acos(cos phi_x cos phi_y)."""
        c = np.cos(self.x[:, 2]) * np.cos(self.x[:, 3])
        return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


def make_integrators(config: SimConfig):
    """``(f_meas, f_ctrl)``: RK4 over one measurement period, and its accumulation over a control
    period (``F(x0, U (3, n), T0 (1, n)) -> X (10, n)``, the states at the n measurement instants).

    The plant (``config.model``) is an input of the underlying functions
    (:func:`~ballbot_sim.dynamics.parametric_integrator`), bound here: one compiled function per
    rate and disturbance serves every plant, so a plant mismatch compiles nothing. Both are
    compiled to C (cached on disk) when ``config.compile``; each is built on first use.
    """
    steps = config.measurement_period_ns // config.integration_period_ns
    n = config.control_period_ns // config.measurement_period_ns
    f_meas = parametric_integrator(config.model.wheel_zenith_deg,
                                   config.integration_period_ns / NS_PER_S, steps,
                                   config.disturbance)
    f_ctrl = f_meas.mapaccum(f"{f_meas.name()}_acc{n}", n)
    theta = plant_vector(config.model)[:, None]
    # the mapped f_ctrl takes the plant once per measurement period (its columns)
    thetas = np.tile(theta, (1, n))
    if config.compile:
        from ballbot_msgs_py.codegen_cache import compiled
        return (_WithPlant(_Lazy(lambda: compiled(f_meas)), theta),
                _WithPlant(_Lazy(lambda: compiled(f_ctrl)), thetas))
    return _WithPlant(f_meas, theta), _WithPlant(f_ctrl, thetas)


class _WithPlant:
    """A parametric integrator with its plant bound: called as ``F(x, u, t0)``."""

    def __init__(self, fn, theta: np.ndarray):
        self._fn = fn
        self._theta = theta

    def __call__(self, *args):
        return self._fn(*args, self._theta)

    def warm(self) -> None:
        """Build (compile) now, when the function is built lazily."""
        if hasattr(self._fn, "warm"):
            self._fn.warm()


class _Lazy:
    """Build (compile) a function on first call, so a lockstep run never compiles ``f_meas``."""

    def __init__(self, build):
        self._build = build
        self._fn = None

    def __call__(self, *args):
        if self._fn is None:
            self.warm()
        return self._fn(*args)

    def warm(self) -> None:
        """Build now (e.g. before the run starts)."""
        if self._fn is None:
            self._fn = _DenseBufferedCall(self._build())


class _DenseBufferedCall:
    """A CasADi function called through preallocated buffers (``codegen_cache.BufferedCall``),
    with array arguments and its first output as a dense (rows, cols) array: the plain call's
    conversion of every argument to a ``DM`` and back was a tenth of the sim's time per
    lockstep period."""

    def __init__(self, fn):
        self._call = BufferedCall(fn)
        self._shape = (fn.size1_out(0), fn.size2_out(0))

    def __call__(self, *args):
        flat = [np.asarray(a, dtype=float).ravel(order="F") for a in args]
        return self._call(*flat).reshape(self._shape, order="F")
