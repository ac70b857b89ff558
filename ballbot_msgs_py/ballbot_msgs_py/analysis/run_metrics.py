"""Summary metrics of one run, from ground truth and the scenario: the keys of ``summary.json``.

Pure (numpy only). The orchestrator feeds it what it heard live; ``orchestrate.py report`` feeds
it what a bag holds; both therefore agree on the definitions:

``min_clearance_m``
    min over time and obstacles of ``||p(t) - O_i(t)|| - r_i - robot_radius`` [m], the obstacles
    at their analytic scenario position ``O_i(t) = O_i(0) + v_i t`` at each ground-truth stamp.
    Other robots (multi-robot scenarios) count as obstacles at their own ground truth, with
    ``r_i`` = their radius. ``collision`` is ``min_clearance_m < 0``.
``final_error_m``
    ``||p(t_end) - r(t_end)||`` [m] with ``r`` the reference (which holds its last waypoint).
``tracking_rmse_m``
    RMS over ground-truth samples of ``||p(t) - r(t)||`` [m].
``max_tilt_deg``
    max over time of the body tilt from vertical, ``arccos(cos(phi_x) cos(phi_y))`` [deg] (the
    angle between the body axis R e_z and e_z; it bounds ``|phi_x|`` and ``|phi_y|`` from above).
``eso_rmse``
    ``{"angles_deg", "rates_deg_s"}``: RMS of the estimate error of the tilt angles (phi_x, phi_y)
    and of their rates, over estimates paired with ground truth of exactly the same stamp.
``nmpc_solve_ms``
    ``{"median", "p95", "max"}`` of the controller's solve times [ms] (from the estimate to the
    command: for a step answered by a QP prepared a period ahead, the feedback phase).
``nmpc_prepare_ms``, ``nmpc_prepared_share``, ``nmpc_qp_binding``
    the preparation phases' times [ms] (run after the previous command), the share of the
    steps answered by a prepared QP, and how hpipm was called (``direct``, ``casadi``).
``real_time_factor``
    sim time over wall time, both measured between the first and the last ground-truth message
    (:func:`real_time_factor`): start-up (compilation, discovery) and shutdown are excluded.
``max_speed_m_s``, ``stopped_and_held``, ``stop``
    see :mod:`ballbot_msgs_py.analysis.motion_metrics` (``stopped_and_held`` is None unless the
    reference ends inside an obstacle).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from ballbot_msgs_py.analysis.motion_metrics import motion_metrics

#: Indices of phi_x, phi_y in q and of their rates in q_dot.
TILT = (2, 3)


def real_time_factor(stamps_ns, arrivals_ns) -> tuple[float, float, float | None]:
    """Sim time over wall time between the first and the last ground-truth message.

    Parameters
    ----------
    stamps_ns : (M,) int
        Sim-time stamps [ns] of every ground-truth message heard, resends included, in any
        order (several robots' messages may be mixed).
    arrivals_ns : (M,) int
        Wall-clock (monotonic) arrival time [ns] of each of those messages.

    Returns
    -------
    (sim_span_s, wall_span_s, rtf)
        ``sim_span_s`` = last stamp - first stamp [s]. ``wall_span_s`` runs from the *last*
        arrival of the first stamp (the simulator re-sends t = 0 until the chain answers: that
        wait is start-up) to the first arrival of the last stamp [s]. ``rtf`` is their ratio,
        None when the wall span is not positive (fewer than two distinct stamps).
    """
    stamps = np.asarray(stamps_ns, dtype=np.int64).ravel()
    arrivals = np.asarray(arrivals_ns, dtype=np.int64).ravel()
    if stamps.shape != arrivals.shape:
        raise ValueError(f"stamps {stamps.shape} and arrivals {arrivals.shape} differ in shape")
    if stamps.size == 0:
        return 0.0, 0.0, None
    first, last = stamps.min(), stamps.max()
    start = arrivals[stamps == first].max()
    end = arrivals[stamps == last].min()
    sim_span = float(last - first) * 1e-9
    wall_span = max(float(end - start) * 1e-9, 0.0)
    return sim_span, wall_span, (sim_span / wall_span if wall_span > 0 else None)


def _finite_or_none(value: float | None) -> float | None:
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def clearances(times: np.ndarray, positions: np.ndarray, obstacle_positions: np.ndarray,
               obstacle_velocities: np.ndarray, obstacle_radii: np.ndarray,
               robot_radius: float = 0.0) -> np.ndarray:
    """Clearance of every sample to every scripted obstacle.

    Parameters
    ----------
    times : (N,) sim times [s].
    positions : (N, 2) ball centres [m].
    obstacle_positions, obstacle_velocities : (M, 2) centres at t = 0 [m] and velocities [m/s].
    obstacle_radii : (M,) radii [m].
    robot_radius : robot radius [m].

    Returns
    -------
    (N, M) ``||p - O(t)|| - r - robot_radius`` [m].
    """
    t = np.asarray(times, dtype=float).reshape(-1)
    p = np.asarray(positions, dtype=float).reshape(-1, 2)
    o0 = np.asarray(obstacle_positions, dtype=float).reshape(-1, 2)
    v = np.asarray(obstacle_velocities, dtype=float).reshape(-1, 2)
    r = np.asarray(obstacle_radii, dtype=float).reshape(-1)
    centres = o0[None, :, :] + v[None, :, :] * t[:, None, None]          # (N, M, 2)
    dist = np.linalg.norm(p[:, None, :] - centres, axis=2)
    return dist - r[None, :] - float(robot_radius)


def min_clearance(times: np.ndarray, positions: np.ndarray, obstacle_positions: np.ndarray,
                  obstacle_velocities: np.ndarray, obstacle_radii: np.ndarray,
                  robot_radius: float = 0.0) -> float | None:
    """Minimum of :func:`clearances` [m]; None without samples or obstacles."""
    c = clearances(times, positions, obstacle_positions, obstacle_velocities, obstacle_radii,
                   robot_radius)
    return float(c.min()) if c.size else None


def min_robot_clearance(times_a: np.ndarray, positions_a: np.ndarray, radius_a: float,
                        times_b: np.ndarray, positions_b: np.ndarray,
                        radius_b: float) -> float | None:
    """Minimum of ``||p_a(t) - p_b(t)|| - r_a - r_b`` over the stamps both robots share [m]."""
    ta = np.round(np.asarray(times_a, dtype=float) * 1e9).astype(np.int64)
    tb = np.round(np.asarray(times_b, dtype=float) * 1e9).astype(np.int64)
    _, ia, ib = np.intersect1d(ta, tb, return_indices=True)
    if ia.size == 0:
        return None
    pa = np.asarray(positions_a, dtype=float).reshape(-1, 2)[ia]
    pb = np.asarray(positions_b, dtype=float).reshape(-1, 2)[ib]
    return float(np.min(np.linalg.norm(pa - pb, axis=1)) - radius_a - radius_b)


def tracking_errors(positions: np.ndarray, reference_positions: np.ndarray) -> np.ndarray:
    """``||p - r||`` per sample (N,) [m]; both arguments (N, 2)."""
    p = np.asarray(positions, dtype=float).reshape(-1, 2)
    r = np.asarray(reference_positions, dtype=float).reshape(-1, 2)
    return np.linalg.norm(p - r, axis=1)


def tilt_deg(phi_x: np.ndarray, phi_y: np.ndarray) -> np.ndarray:
    """Body tilt from vertical ``arccos(cos phi_x cos phi_y)`` [deg], elementwise."""
    c = np.cos(np.asarray(phi_x, dtype=float)) * np.cos(np.asarray(phi_y, dtype=float))
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


def pair_by_stamp(stamps_a: Sequence[int], stamps_b: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    """Indices (ia, ib) of the samples whose integer-ns stamps are equal (first occurrence each)."""
    a = np.asarray(stamps_a, dtype=np.int64)
    b = np.asarray(stamps_b, dtype=np.int64)
    _, ia, ib = np.intersect1d(a, b, return_indices=True)
    return ia, ib


def eso_rmse(truth_stamps: Sequence[int], truth_q: np.ndarray, truth_qd: np.ndarray,
             est_stamps: Sequence[int], est_q: np.ndarray, est_qd: np.ndarray) -> dict:
    """RMS estimate error of the tilt angles and their rates, on exactly matching stamps.

    Parameters
    ----------
    truth_stamps, est_stamps : integer sim times [ns].
    truth_q, truth_qd, est_q, est_qd : (N, 5) q [m, rad] and q_dot [m/s, rad/s].

    Returns
    -------
    ``{"angles_deg": float | None, "rates_deg_s": float | None, "samples": int}``.
    """
    ia, ib = pair_by_stamp(truth_stamps, est_stamps)
    if ia.size == 0:
        return {"angles_deg": None, "rates_deg_s": None, "samples": 0}
    cols = list(TILT)
    dq = np.asarray(truth_q, dtype=float)[ia][:, cols] - np.asarray(est_q, dtype=float)[ib][:, cols]
    dqd = (np.asarray(truth_qd, dtype=float)[ia][:, cols]
           - np.asarray(est_qd, dtype=float)[ib][:, cols])
    return {"angles_deg": _finite_or_none(np.degrees(np.sqrt(np.mean(dq ** 2)))),
            "rates_deg_s": _finite_or_none(np.degrees(np.sqrt(np.mean(dqd ** 2)))),
            "samples": int(ia.size)}


def solve_stats(solve_ms: Sequence[float]) -> dict:
    """``{"median", "p95", "max", "count"}`` of solve times [ms]; values None when empty."""
    x = np.asarray([v for v in solve_ms if v is not None and math.isfinite(v)], dtype=float)
    if x.size == 0:
        return {"median": None, "p95": None, "max": None, "count": 0}
    return {"median": float(np.median(x)), "p95": float(np.percentile(x, 95)),
            "max": float(x.max()), "count": int(x.size)}


def summarize(*, scenario, times: np.ndarray, q: np.ndarray, robot_index: int = 0,
              others: Sequence[tuple[np.ndarray, np.ndarray, float]] = (),
              reference=None) -> dict:
    """Ground-truth metrics of one robot.

    Parameters
    ----------
    scenario : ballbot_msgs_py.scenario.Scenario
    times : (N,) ground-truth sim times [s], increasing.
    q : (N, 5) ground-truth generalized coordinates.
    robot_index : index into ``scenario.robot_specs``.
    others : (times, positions (K, 2), radius) of other robots, treated as obstacles.
    reference : object with ``positions(times) -> (N, 2)``, or None to use the robot's scenario
        reference (None there means an external planner: tracking metrics are then None).

    Returns
    -------
    dict with min_clearance_m, collision, final_error_m, tracking_rmse_m, max_tilt_deg, samples.
    """
    spec = scenario.robot_specs[robot_index]
    t = np.asarray(times, dtype=float).reshape(-1)
    q = np.asarray(q, dtype=float).reshape(-1, 5)
    out = {"min_clearance_m": None, "collision": False, "final_error_m": None,
           "tracking_rmse_m": None, "max_tilt_deg": None, "samples": int(t.size)}
    if t.size == 0:
        return out
    pos = q[:, :2]
    candidates = []
    if scenario.obstacles:
        o0, v, r = scenario.obstacle_arrays()
        candidates.append(min_clearance(t, pos, o0, v, r, spec.radius))
    for t_o, p_o, r_o in others:
        candidates.append(min_robot_clearance(t, pos, spec.radius, t_o, p_o, r_o))
    candidates = [c for c in candidates if c is not None]
    if candidates:
        out["min_clearance_m"] = _finite_or_none(min(candidates))
        out["collision"] = bool(min(candidates) < 0.0 or not math.isfinite(min(candidates)))
    ref = reference if reference is not None else spec.reference
    if ref is not None:
        err = tracking_errors(pos, ref.positions(t))
        out["final_error_m"] = _finite_or_none(err[-1])
        out["tracking_rmse_m"] = _finite_or_none(np.sqrt(np.mean(err ** 2)))
    tilt = tilt_deg(q[:, 2], q[:, 3])
    out["max_tilt_deg"] = _finite_or_none(np.max(tilt)) if np.isfinite(tilt).all() else None
    return out


def _number(text: str) -> float | None:
    try:
        value = float(text)
    except (TypeError, ValueError):
        return None
    return value if math.isfinite(value) else None


#: Diagnostic keys read from the controller's and the simulator's statuses.
#: (key, factor to ms): nmpc_node publishes ``solve_time`` in seconds.
SOLVE_KEYS = (("solve_time_ms", 1.0), ("solve_ms", 1.0), ("solve_time", 1000.0))
FALLBACK_KEYS = ("fallback_count", "fallbacks", "solver_fallbacks")
DEADLINE_KEYS = ("deadline_misses", "missed_deadlines", "deadline_miss_count")


def solve_ms_of(values: Mapping) -> float | None:
    """The solve time [ms] in one controller status's values, or None."""
    for key, factor in SOLVE_KEYS:
        if key in values and _number(values[key]) is not None:
            return _number(values[key]) * factor
    return None


def step_samples(stamp: int, values: Mapping) -> list[tuple[int, float, float | None]]:
    """``(stamp_ns, solve_ms, prepare_ms or None)`` of one controller status: every entry of its
    step log (:mod:`ballbot_msgs_py.step_log`), else the one step the status reports."""
    from ballbot_msgs_py.step_log import STEP_LOG_KEY, parse_step_log

    if STEP_LOG_KEY in values:
        return [(s, solve, prepare if prepare > 0 else None)
                for s, solve, prepare in parse_step_log(values[STEP_LOG_KEY])]
    solve = solve_ms_of(values)
    if solve is None:
        return []
    prepare = _number(values.get("prepare_time"))
    return [(stamp, solve, prepare * 1000.0 if prepare else None)]


def diagnostic_figures(records: Sequence[tuple[int, str, Mapping]]) -> dict:
    """Solve times and counters from ``/diagnostics`` records ``(stamp_ns, name, {key: value})``.

    Solve times: one sample per (status name, step stamp) of a status whose name mentions
    ``nmpc``: every step of its step log, or, without one, the first key of :data:`SOLVE_KEYS`. Fallbacks and deadline misses are
    cumulative counters: the last value of each status is taken, summed over statuses.
    """
    solve: dict[tuple[str, int], float] = {}
    prepare: dict[tuple[str, int], float] = {}
    fallbacks: dict[str, float] = {}
    misses: dict[str, float] = {}
    prepared: dict[str, tuple[float, float]] = {}
    bindings: set[str] = set()
    for stamp, name, values in records:
        if "nmpc" in name.lower():
            if values.get("qp_binding"):
                bindings.add(str(values["qp_binding"]))
            for step, solve_ms, prepare_ms in step_samples(stamp, values):
                solve.setdefault((name, step), solve_ms)
                if prepare_ms is not None:
                    prepare.setdefault((name, step), prepare_ms)
            used, commands = _number(values.get("prepared_used")), _number(values.get("commands"))
            if used is not None and commands:
                prepared[name] = (used, commands)
        for table, keys in ((fallbacks, FALLBACK_KEYS), (misses, DEADLINE_KEYS)):
            for key in keys:
                if key in values and _number(values[key]) is not None:
                    table[name] = max(table.get(name, 0.0), _number(values[key]))
                    break
    used = sum(u for u, _ in prepared.values())
    commands = sum(c for _, c in prepared.values())
    return {"nmpc_solve_ms": solve_stats(list(solve.values())),
            # steps answered by a QP prepared a period ahead: their solve time is the feedback
            # phase; the preparation ran after the previous command
            "nmpc_prepare_ms": solve_stats(list(prepare.values())),
            "nmpc_prepared_share": round(used / commands, 4) if commands else None,
            # how the controllers called hpipm (direct / casadi), or their QP plugin or solver
            "nmpc_qp_binding": ", ".join(sorted(bindings)) or None,
            "solver_fallbacks": int(sum(fallbacks.values())) if fallbacks else None,
            "deadline_misses": int(sum(misses.values())) if misses else None}


def build_summary(scenario, truth: Mapping[str, tuple], estimate: Mapping[str, tuple],
                  diagnostics: Sequence[tuple[int, str, Mapping]], wall_time_s: float,
                  references: Mapping[str, object] | None = None,
                  sim_span_s: float | None = None) -> dict:
    """The content of ``summary.json``.

    Parameters
    ----------
    scenario : Scenario
    truth, estimate : {namespace: (stamps_ns (N,), q (N, 5), q_dot (N, 5))}, stamps unique and
        increasing.
    diagnostics : ``(stamp_ns, status name, {key: value})`` records.
    wall_time_s : wall time between the first and the last ground-truth message [s] (see
        :func:`real_time_factor`).
    references : {namespace: reference with ``positions``} overriding the scenario's (e.g. the
        plan read from a bag).
    sim_span_s : sim time covered by ``wall_time_s`` [s]; default: the last ground-truth stamp.

    Returns
    -------
    dict: scenario, sim_time_s, wall_time_s, real_time_factor, min_clearance_m, collision,
    final_error_m, tracking_rmse_m, max_tilt_deg, eso_rmse, nmpc_solve_ms, solver_fallbacks,
    deadline_misses; with several robots also ``robots: {namespace: per-robot metrics}``.
    """
    references = dict(references or {})
    specs = scenario.robot_specs
    per_robot = {}
    sim_time = 0.0
    for i, spec in enumerate(specs):
        stamps, q, qd = truth.get(spec.namespace, (np.zeros(0, np.int64), np.zeros((0, 5)),
                                                   np.zeros((0, 5))))
        t = np.asarray(stamps, dtype=np.int64) * 1e-9
        if t.size:
            sim_time = max(sim_time, float(t[-1]))
        others = []
        for j, other in enumerate(specs):
            if j != i and other.namespace in truth:
                s_o, q_o, _ = truth[other.namespace]
                others.append((np.asarray(s_o) * 1e-9, np.asarray(q_o)[:, :2], other.radius))
        metrics = summarize(scenario=scenario, times=t, q=q, robot_index=i, others=others,
                            reference=references.get(spec.namespace))
        motion = motion_metrics(scenario if len(specs) == 1 else None, t, q,
                                qd if len(t) == len(qd) else None, spec.radius)
        metrics["max_speed_m_s"] = motion["max_speed_m_s"]
        if len(specs) == 1:
            metrics.update(stopped_and_held=motion["stopped_and_held"], stop=motion["stop"])
        e_stamps, e_q, e_qd = estimate.get(spec.namespace, ((), np.zeros((0, 5)),
                                                            np.zeros((0, 5))))
        metrics["eso_rmse"] = eso_rmse(stamps, q, qd, e_stamps, e_q, e_qd)
        per_robot[spec.namespace] = metrics

    def worst(key, pick):
        values = [m[key] for m in per_robot.values() if m[key] is not None]
        return pick(values) if values else None

    summary = {
        "scenario": scenario.name,
        "sim_time_s": sim_time,
        "wall_time_s": float(wall_time_s),
        "real_time_factor": ((sim_time if sim_span_s is None else sim_span_s) / wall_time_s
                             if wall_time_s > 0 else None),
        "min_clearance_m": worst("min_clearance_m", min),
        "collision": any(m["collision"] for m in per_robot.values()),
        "final_error_m": worst("final_error_m", max),
        "tracking_rmse_m": worst("tracking_rmse_m", max),
        "max_tilt_deg": worst("max_tilt_deg", max),
        "max_speed_m_s": worst("max_speed_m_s", max),
        "stopped_and_held": per_robot[specs[0].namespace].get("stopped_and_held"),
        "stop": per_robot[specs[0].namespace].get("stop"),
        "eso_rmse": {k: worst_eso(per_robot, k) for k in ("angles_deg", "rates_deg_s")},
    }
    summary.update(diagnostic_figures(diagnostics))
    if len(specs) > 1:
        summary["robots"] = per_robot
        summary["robot_pairs"] = robot_pairs(specs, truth)
        gaps = [p["min_distance_m"] for p in summary["robot_pairs"]
                if p["min_distance_m"] is not None]
        summary["min_robot_distance_m"] = min(gaps) if gaps else None
    return summary


def robot_pairs(specs, truth: Mapping[str, tuple]) -> list[dict]:
    """Per pair of robots: the minimum centre distance from ground truth vs the sum of radii.

    Returns
    -------
    list of ``{"robots": [ns_a, ns_b], "min_distance_m", "at_s", "sum_of_radii_m"}``; distances
    [m] over the stamps both robots share (None when they share none), ``at_s`` its sim time.
    """
    out = []
    for i, a in enumerate(specs):
        for b in specs[i + 1:]:
            entry = {"robots": [a.namespace, b.namespace], "min_distance_m": None, "at_s": None,
                     "sum_of_radii_m": float(a.radius + b.radius)}
            if a.namespace in truth and b.namespace in truth:
                s_a, q_a, _ = truth[a.namespace]
                s_b, q_b, _ = truth[b.namespace]
                common, ia, ib = np.intersect1d(np.asarray(s_a, dtype=np.int64),
                                                np.asarray(s_b, dtype=np.int64),
                                                return_indices=True)
                if common.size:
                    gap = np.linalg.norm(np.asarray(q_a)[ia, :2] - np.asarray(q_b)[ib, :2],
                                         axis=1)
                    k = int(np.argmin(gap))
                    entry["min_distance_m"] = _finite_or_none(gap[k])
                    entry["at_s"] = float(common[k]) * 1e-9
            out.append(entry)
    return out


def worst_eso(per_robot: Mapping[str, dict], key: str) -> float | None:
    """Largest ESO RMS ``key`` over robots (None when no robot has one)."""
    values = [m["eso_rmse"][key] for m in per_robot.values() if m["eso_rmse"][key] is not None]
    return max(values) if values else None
