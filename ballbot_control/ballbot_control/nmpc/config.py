"""The NMPC's options as one validated, frozen object (the acados pattern): ``NmpcConfig``.

Pure (no rclpy). Every field is a ROS parameter of ``nmpc_node`` under ``nmpc.``; its unit and
range are documented below (``describe``), which ``--help`` and the parameter descriptors use.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ballbot_control.nmpc.hpipm_direct import MODE_CODES
from ballbot_control.nmpc.solvers import SOLVERS
from ballbot_msgs_py.config import require
from ballbot_msgs_py.param_specs import ParamDoc, describe

QP_SOLVERS = ("osqp", "qpoases", "hpipm", "qrqp", "daqp", "piqp", "proxqp")
#: hpipm's preset modes, fastest first (hpipm's ``d_ocp_qp_ipm_arg_set_default``)
HPIPM_MODES = tuple(MODE_CODES)
#: how the real-time iterations call hpipm (ballbot_control.nmpc.hpipm_direct)
HPIPM_BINDINGS = ("auto", "direct", "casadi")


@dataclass(frozen=True)
class NmpcConfig:
    """NMPC settings. Times in s, torques in N m, angles in deg, distances in m."""

    horizon: float = 1.0
    step: float = 0.1
    control_period: float = 0.02
    #: the first shooting interval is one control period (the other N - 1 share the rest of the
    #: horizon), so the CBF, speed and tilt rows hold at the state the command in force reaches
    #: before the next solve; with N equal intervals they hold 0.1 s ahead only, and in between
    #: the executed 20 ms can dip into a barrier or lunge past the speed bound (docs/SAFETY.md)
    short_first_interval: bool = True
    solver: str = "sqp_rti"
    qp_solver: str = "hpipm"
    #: hpipm's preset; speed_abs skips the residual computation in each iteration (the
    #: iterations stop on the complementarity gap alone): the QP 9-25 % faster than "speed",
    #: the same collisions, falls and speed excursions on the safety screen (docs/PERFORMANCE.md)
    hpipm_mode: str = "speed_abs"
    #: "direct": hpipm and a BLASFEO built for AVX2 + FMA, called through ctypes with every
    #: object created once; "casadi": CasADi's plugin (generic BLASFEO, objects per call);
    #: "auto": direct where its library loads (docs/PERFORMANCE.md, "hpipm called directly")
    hpipm_binding: str = "auto"
    sqp_iterations: int = 1
    initial_sqp_iterations: int = 30
    max_iter: int = 200
    ipopt_hessian: str = "exact"
    compile: bool = True
    weights_q: tuple[float, float, float, float, float] = (1.0, 1.0, 1.0, 1.0, 1.0)
    weights_qdot: tuple[float, float, float, float, float] = (0.1, 0.1, 1.0, 1.0, 0.1)
    weights_u: tuple[float, float, float] = (0.1, 0.1, 0.1)
    #: 1/(N m)^2; weight on |u_0 - u_prev|^2, the first torque's change from the command sent
    #: last period (0: off). It damps the period-to-period torque alternation that a plant off
    #: the model starts through d_hat's echo of each torque; 0.5 already costs the balance
    #: (docs/SAFETY.md, "The torque-rate term")
    torque_rate_weight: float = 0.02
    torque_limit: float = 5.0
    tilt_limit_deg: float = 15.0
    #: m/s; the ball speed over the horizon stays within it (soft rows, see solvers.soft_rows)
    speed_limit: float = 1.0
    #: m/s; the plan's speed rows sit this far inside speed_limit (half of it at the short first
    #: node): the closed loop's ripple through the ESO (under model mismatch and the paper's
    #: D(t)) rides above the plan
    speed_margin: float = 0.2
    #: rad/s; |phi_x_dot|, |phi_y_dot|, |psi_dot| over the horizon (soft rows; 0: no rows). A
    #: one-iteration plan linearized along a diverging guess otherwise spins the body (a yaw
    #: rate of 203 rad/s measured) and the next QP fails (docs/SAFETY.md)
    body_rate_limit: float = 5.0
    use_cbf: bool = True
    use_disturbance_compensation: bool = True
    cbf_lambda: float = 10.0
    robot_radius: float = 0.0
    safety_margin: float = 0.04
    #: s; a moving obstacle's safety radius grows by this times its speed: two movers closing
    #: from either side trapped a robot that hugged them at the static margin (docs/SAFETY.md)
    mover_margin: float = 0.1
    max_obstacles: int = 4
    reach_speed: float = 1.0
    relevance_margin: float = 0.5
    slack_weight_l1: float = 1.0e3
    slack_weight_l2: float = 1.0e4
    tilt_slack_weight_l1: float = 1.0e3
    tilt_slack_weight_l2: float = 1.0e5
    #: speed slack penalty: per (m/s) and per (m/s)^2 of excess, each stage
    speed_slack_weight_l1: float = 1.0e3
    speed_slack_weight_l2: float = 1.0e5
    time_budget: float | None = None
    #: prepare each step's QP one control period ahead, after the command is sent (the
    #: real-time iteration's preparation / feedback split, nmpc/preparation.py): the step
    #: between an estimate and its command is then the QP alone
    preparation: bool = True
    #: largest change of any reference entry [m, m/s] between preparation and feedback
    preparation_reference_tolerance: float = 0.01
    #: s; largest gap between the prepared instant and the one a real-time step is posed at
    preparation_time_tolerance: float = 0.005
    #: largest |estimate - predicted state| entry [m, rad, m/s, rad/s] for a prepared QP: the
    #: paper's D(t) alone moves the rates by up to 0.11 rad/s within one period (measured)
    preparation_state_tolerance: float = 0.15
    #: largest change of a d_hat entry [m/s^2, rad/s^2] for a prepared QP (under D(t) up to
    #: 0.62 between two periods, measured)
    preparation_disturbance_tolerance: float = 1.0
    #: the reference governor (reference/governor.py): a goal inside an obstacle is replaced by
    #: a stop point stop_distance [m] outside the obstacle's safety radius
    use_reference_governor: bool = True
    stop_distance: float = 0.1
    #: the governor also stops the robot in front of a gap too narrow for its body, when the
    #: reference runs through it (reference/governor.py): on the safety screen 3 collisions and
    #: 1 run above 1 m/s of 320, against 5 and 3 without (docs/SAFETY.md)
    closed_gaps: bool = True
    #: s; the ESO's d_hat acts on stage k with weight exp(-k step / disturbance_decay) (0: held
    #: over the whole horizon)
    disturbance_decay: float = 0.05
    #: s; first-order low-pass of d_hat over the control steps before it enters the plan (0: raw)
    disturbance_filter: float = 0.05

    def __post_init__(self):
        require(self.horizon > 0.0, "horizon", f"must be > 0 s, got {self.horizon}")
        require(self.step > 0.0, "step", f"must be > 0 s, got {self.step}")
        ratio = self.horizon / self.step
        require(abs(ratio - round(ratio)) < 1e-6 and round(ratio) >= 1, "step",
                f"must divide horizon {self.horizon} into whole intervals, got {self.step}")
        require(self.control_period > 0.0, "control_period",
                f"must be > 0 s, got {self.control_period}")
        require(self.solver in SOLVERS, "solver",
                f"must be one of {sorted(SOLVERS)}, got {self.solver!r}")
        require(self.qp_solver in QP_SOLVERS, "qp_solver",
                f"must be one of {list(QP_SOLVERS)}, got {self.qp_solver!r}")
        require(self.hpipm_mode in HPIPM_MODES, "hpipm_mode",
                f"must be one of {list(HPIPM_MODES)}, got {self.hpipm_mode!r}")
        require(self.hpipm_binding in HPIPM_BINDINGS, "hpipm_binding",
                f"must be one of {list(HPIPM_BINDINGS)}, got {self.hpipm_binding!r}")
        require(self.sqp_iterations >= 0, "sqp_iterations", f"must be >= 0, got {self.sqp_iterations}")
        require(self.initial_sqp_iterations >= 0, "initial_sqp_iterations",
                f"must be >= 0, got {self.initial_sqp_iterations}")
        require(self.ipopt_hessian in ("exact", "limited-memory"), "ipopt_hessian",
                f"must be exact or limited-memory, got {self.ipopt_hessian!r}")
        require(self.max_iter >= 0, "max_iter", f"must be >= 0, got {self.max_iter}")
        for name in ("weights_q", "weights_qdot", "weights_u"):
            require(all(v >= 0.0 for v in getattr(self, name)), name, "weights must be >= 0")
        require(all(v > 0.0 for v in self.weights_u), "weights_u", "must be > 0")
        require(self.torque_limit > 0.0, "torque_limit", f"must be > 0, got {self.torque_limit}")
        require(0.0 < self.tilt_limit_deg < 90.0, "tilt_limit_deg",
                f"must be in (0, 90), got {self.tilt_limit_deg}")
        require(self.speed_limit > 0.0, "speed_limit",
                f"must be > 0 m/s, got {self.speed_limit}")
        require(0.0 <= self.speed_margin < self.speed_limit, "speed_margin",
                f"must be in [0, speed_limit = {self.speed_limit}) m/s, got {self.speed_margin}")
        require(self.body_rate_limit >= 0.0, "body_rate_limit",
                f"must be >= 0 rad/s, got {self.body_rate_limit}")
        require(self.cbf_lambda > 0.0, "cbf_lambda", f"must be > 0, got {self.cbf_lambda}")
        require(self.robot_radius >= 0.0, "robot_radius", f"must be >= 0, got {self.robot_radius}")
        require(self.safety_margin >= 0.0, "safety_margin",
                f"must be >= 0, got {self.safety_margin}")
        require(self.mover_margin >= 0.0, "mover_margin",
                f"must be >= 0 s, got {self.mover_margin}")
        require(self.max_obstacles >= 0, "max_obstacles", f"must be >= 0, got {self.max_obstacles}")
        require(self.reach_speed >= 0.0, "reach_speed", f"must be >= 0, got {self.reach_speed}")
        require(self.slack_weight_l1 >= 0.0 and self.slack_weight_l2 > 0.0, "slack_weight_l2",
                "slack weights must be >= 0 (l1) and > 0 (l2)")
        require(self.tilt_slack_weight_l1 >= 0.0 and self.tilt_slack_weight_l2 > 0.0,
                "tilt_slack_weight_l2", "tilt slack weights must be >= 0 (l1) and > 0 (l2)")
        require(self.speed_slack_weight_l1 >= 0.0 and self.speed_slack_weight_l2 > 0.0,
                "speed_slack_weight_l2", "speed slack weights must be >= 0 (l1) and > 0 (l2)")
        require(self.disturbance_decay >= 0.0, "disturbance_decay",
                f"must be >= 0 s, got {self.disturbance_decay}")
        require(self.torque_rate_weight >= 0.0, "torque_rate_weight",
                f"must be >= 0, got {self.torque_rate_weight}")
        require(self.disturbance_filter >= 0.0, "disturbance_filter",
                f"must be >= 0 s, got {self.disturbance_filter}")
        require(self.stop_distance >= 0.0, "stop_distance",
                f"must be >= 0 m, got {self.stop_distance}")
        for name in ("preparation_reference_tolerance", "preparation_state_tolerance",
                     "preparation_disturbance_tolerance", "preparation_time_tolerance"):
            require(getattr(self, name) >= 0.0, name, f"must be >= 0, got {getattr(self, name)}")
        require(self.time_budget is None or self.time_budget >= 0.0, "time_budget",
                f"must be >= 0 s or null, got {self.time_budget}")

    @property
    def stages(self) -> int:
        """Shooting intervals N."""
        return int(round(self.horizon / self.step))

    @property
    def interval_lengths(self) -> np.ndarray:
        """The N shooting intervals [s], (N,): ``step`` each, or with ``short_first_interval``
        one ``control_period`` first and the rest of the horizon split evenly."""
        n = self.stages
        if self.short_first_interval and n > 1 and self.control_period < self.step:
            rest = (self.horizon - self.control_period) / (n - 1)
            return np.array([self.control_period] + [rest] * (n - 1))
        return np.full(n, self.step)

    @property
    def node_times(self) -> np.ndarray:
        """Times of the N + 1 shooting nodes after the problem's start [s], (N + 1,)."""
        return np.concatenate([[0.0], np.cumsum(self.interval_lengths)])

    def replace(self, **changes) -> "NmpcConfig":
        """A validated copy with some fields changed."""
        return dataclasses.replace(self, **changes)


describe(NmpcConfig, {
    "horizon": ParamDoc("prediction horizon T (Table 1)", "s", "(0, inf)"),
    "step": ParamDoc("shooting interval; N = horizon / step must be whole", "s", "(0, inf)"),
    "short_first_interval": ParamDoc("the first shooting interval is one control period (the "
                                     "constraints then hold where the command takes the robot "
                                     "before the next solve); the other N - 1 share the rest"),
    "control_period": ParamDoc("set by nmpc_node from control_rate", "s", derived=True),
    "solver": ParamDoc("sqp_rti (real-time iterations) or ipopt (the reference)"),
    "qp_solver": ParamDoc("QP solver of the RTI: " + ", ".join(QP_SOLVERS)),
    "hpipm_mode": ParamDoc("hpipm's preset: " + ", ".join(HPIPM_MODES) + " (fastest first)"),
    "hpipm_binding": ParamDoc("how hpipm is called: auto (direct where its library loads), "
                              "direct (AVX2 BLASFEO through ctypes) or casadi (CasADi's plugin)"),
    "sqp_iterations": ParamDoc("Gauss-Newton SQP iterations per control step", "", "[0, inf)"),
    "initial_sqp_iterations": ParamDoc("SQP iterations of the first (cold) step", "",
                                       "[0, inf)"),
    "max_iter": ParamDoc("IPOPT iteration limit", "", "[0, inf)"),
    "ipopt_hessian": ParamDoc("IPOPT Hessian: exact or limited-memory"),
    "compile": ParamDoc("compile the RTI's stage functions to C (cached)"),
    "weights_q": ParamDoc("stage weights on q - q_r (Table 1: Q = I5), each >= 0"),
    "weights_qdot": ParamDoc("stage weights on q_dot - q_dot_r, each >= 0"),
    "weights_u": ParamDoc("stage weights on the wheel torques, each > 0"),
    "torque_rate_weight": ParamDoc("weight on the first torque's change from the last command "
                                   "sent, |u_0 - u_prev|^2 (damps step-to-step chatter)",
                                   "1/(N m)^2", "[0, inf)"),
    "torque_limit": ParamDoc("NMPC bound on each wheel torque (below the plant's saturation)",
                             "N m", "(0, inf)"),
    "tilt_limit_deg": ParamDoc("bound on |phi_x| and |phi_y| over the horizon", "deg",
                               "(0, 90)"),
    "use_cbf": ParamDoc("ablation: false removes the CBF obstacle constraints"),
    "use_disturbance_compensation": ParamDoc("ablation: false ignores the ESO's d_hat"),
    "cbf_lambda": ParamDoc("CBF decay rate lambda (Table 1); gamma = 1 - exp(-lambda step)",
                           "1/s", "(0, inf)"),
    "robot_radius": ParamDoc("added to every obstacle radius", "m", "[0, inf)"),
    "safety_margin": ParamDoc("added as well (model error; the CBF holds at the nodes only)", "m",
                              "[0, inf)"),
    "max_obstacles": ParamDoc("obstacle slots in the problem (the nearest relevant ones)", "",
                              "[0, inf)"),
    "reach_speed": ParamDoc("speed the robot may add within the horizon (relevance test)",
                            "m/s", "[0, inf)"),
    "relevance_margin": ParamDoc("distance beyond reach at which an obstacle still counts", "m"),
    "slack_weight_l1": ParamDoc("L1 penalty on the CBF slack", "1/m^2", "[0, inf)"),
    "slack_weight_l2": ParamDoc("L2 penalty on the CBF slack", "1/m^4", "(0, inf)"),
    "tilt_slack_weight_l1": ParamDoc("L1 penalty on the tilt-bound slack", "1/rad", "[0, inf)"),
    "tilt_slack_weight_l2": ParamDoc("L2 penalty on the tilt-bound slack", "1/rad^2",
                                     "(0, inf)"),
    "preparation": ParamDoc("prepare each step's QP one control period ahead (after the command "
                            "is sent); the estimate then waits for the QP alone"),
    "preparation_reference_tolerance": ParamDoc("largest reference change [m, m/s] between "
                                                "preparation and feedback; beyond it the step "
                                                "is solved whole", "", "[0, inf)"),
    "preparation_time_tolerance": ParamDoc("largest gap between the prepared instant and a "
                                           "real-time step's", "s", "[0, inf)"),
    "preparation_state_tolerance": ParamDoc("largest gap [m, rad, m/s, rad/s] between the "
                                            "estimate and the state the QP was prepared at; "
                                            "beyond it the step is solved whole", "", "[0, inf)"),
    "preparation_disturbance_tolerance": ParamDoc("largest change of d_hat [m/s^2, rad/s^2] "
                                                  "since the preparation; beyond it the step is "
                                                  "solved whole", "", "[0, inf)"),
    "time_budget": ParamDoc("set by nmpc_node (realtime mode only)", "wall s", derived=True),
    "speed_limit": ParamDoc("bound on the ball speed over the horizon (soft rows, an octagon "
                            "inscribed in the circle of this radius)", "m/s", "(0, inf)"),
    "speed_margin": ParamDoc("the plan's speed rows use speed_limit minus this, half of it at a "
                             "short first node (room for the closed loop's ripple above the "
                             "plan; < speed_limit)", "m/s",
                             "[0, inf)"),
    "body_rate_limit": ParamDoc("bound on the tilt and yaw rates over the horizon (soft rows, "
                                "weighted as the tilt slack); 0 leaves the rates free", "rad/s",
                                "[0, inf)"),
    "mover_margin": ParamDoc("a moving obstacle's safety radius grows by this times its "
                             "speed", "s", "[0, inf)"),
    "speed_slack_weight_l1": ParamDoc("L1 penalty on the speed-bound slack", "s/m", "[0, inf)"),
    "speed_slack_weight_l2": ParamDoc("L2 penalty on the speed-bound slack", "s^2/m^2",
                                      "(0, inf)"),
    "use_reference_governor": ParamDoc("a goal inside an obstacle becomes a stop point in front "
                                       "of it (reference/governor.py)"),
    "closed_gaps": ParamDoc("the governor also stops in front of a gap between two obstacles "
                            "too narrow for the robot's body, when the reference runs through "
                            "it"),
    "stop_distance": ParamDoc("distance of the governor's stop point outside the obstacle's "
                              "safety radius", "m", "[0, inf)"),
    "disturbance_decay": ParamDoc("time constant of d_hat's weight over the horizon; 0 holds it",
                                  "s", "[0, inf)"),
    "disturbance_filter": ParamDoc("time constant of the low-pass on d_hat between control steps; "
                                   "0 uses it raw", "s", "[0, inf)"),
})
