"""The NMPC node's policy without ROS: lockstep obstacle gate, obstacle loss and recovery,
stale estimates, fallback report, the braking profile and the safe stop (hold point, held
obstacles, expired timed paths). Times are integer nanoseconds throughout."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ballbot_control.nmpc.controller import StateEstimate
from ballbot_control.nmpc.safe_stop import (PathExpiry, SafeStop, SafeStopConfig, StopCause,
                                            clear_point, final_positions, held_obstacles)
from ballbot_control.nmpc.supervision import (EstimateAge, FallbackReport, GateAction,
                                              ObstacleGate, ObstacleWatch, PublisherPresence)
from ballbot_control.reference.trajectory import BrakingReference
from ballbot_msgs_py.config import ConfigError
from ballbot_msgs_py.obstacle_markers import ObstacleEstimate

MS = 1_000_000
NS = 1_000_000_000
T = 20 * MS                      # control period


def est(t_ns, x=None):
    return StateEstimate(t_ns, np.zeros(10) if x is None else np.asarray(x, float))


def obstacle(i=0, pos=(1.0, 1.0), vel=(0.0, 0.0), r=0.3, stamp=0):
    return ObstacleEstimate(i, np.array(pos), np.array(vel), r, stamp)


# ---- ObstacleGate -------------------------------------------------------------------------------

def test_gate_waits_for_the_obstacles_of_the_estimate_stamp_then_releases_it():
    gate = ObstacleGate(timeout_ns=500 * MS)
    obs_a = [obstacle(stamp=0)]
    assert gate.add(0, obs_a) is None                   # nothing held yet
    d = gate.offer(est(0), wall_ns=0, wait=True)
    assert d.action is GateAction.SOLVE and d.obstacles is obs_a
    d = gate.offer(est(T), wall_ns=10, wait=True)       # its message is not here: held
    assert d.action is GateAction.WAIT and gate.pending.stamp_ns == T
    assert gate.add(T - 5, [obstacle(stamp=T - 5)]) is None    # another stamp does not release
    obs_b = [obstacle(stamp=T)]
    released = gate.add(T, obs_b)
    assert released is not None and released.stamp_ns == T and gate.pending is None
    assert gate.obstacles_for(T) is obs_b


def test_gate_wait_is_bounded_by_the_wall_timeout():
    gate = ObstacleGate(timeout_ns=500 * MS)
    gate.add(0, [obstacle()])
    assert gate.offer(est(T), wall_ns=1_000, wait=True).action is GateAction.WAIT
    assert gate.expire(1_000 + 500 * MS - 1) is None
    released = gate.expire(1_000 + 500 * MS)
    assert released.stamp_ns == T and gate.pending is None
    assert gate.expire(10 * NS) is None                 # released once
    assert gate.latest_stamp_ns == 0


def test_gate_without_waiting_uses_the_exact_stamp_else_the_latest():
    gate = ObstacleGate(timeout_ns=0)
    a, b = [obstacle(stamp=0)], [obstacle(stamp=T)]
    gate.add(T, b)
    gate.add(0, a)                                      # older, arriving late: not the latest
    assert gate.latest is b
    assert gate.offer(est(0), 0, wait=False).obstacles is a
    assert gate.offer(est(5 * T), 0, wait=False).obstacles is b
    assert gate.offer(est(5 * T), 0, wait=True).action is GateAction.WAIT


def test_gate_remembers_only_the_most_recent_stamps():
    gate = ObstacleGate(timeout_ns=0, keep=3)
    for k in range(6):
        gate.add(k * T, [obstacle(stamp=k * T)])
    assert [gate.has(k * T) for k in range(6)] == [False] * 3 + [True] * 3


def test_a_solved_estimate_clears_the_held_one():
    gate = ObstacleGate(timeout_ns=NS)
    gate.offer(est(T), 0, wait=True)
    assert gate.offer(est(2 * T), 0, wait=False).action is GateAction.SOLVE
    assert gate.pending is None and gate.expire(10 * NS) is None


# ---- ObstacleWatch ------------------------------------------------------------------------------

def test_no_loss_before_any_obstacle_message():
    watch = ObstacleWatch(100 * MS)
    assert not watch.check(100 * NS, 100 * NS)
    assert not watch.wait_timed_out(T)
    assert not watch.lost


def test_loss_after_the_timeout_and_recovery_on_the_next_message():
    watch = ObstacleWatch(100 * MS)
    assert watch.message(1 * NS) is False
    assert not watch.check(1 * NS + 100 * MS, 1 * NS + 100 * MS)     # exactly the timeout
    assert watch.check(1 * NS + 100 * MS + 1, 1 * NS + 120 * MS)     # one ns more
    assert watch.lost and watch.lost_since_ns == 1 * NS + 120 * MS
    assert not watch.check(5 * NS, 5 * NS)                             # reported once
    assert watch.lost_since_ns == 1 * NS + 120 * MS
    assert watch.message(5 * NS) is True and not watch.lost
    assert watch.message(5 * NS + T) is False


def test_an_old_message_does_not_move_the_latest_stamp_back():
    watch = ObstacleWatch(100 * MS)
    watch.message(2 * NS)
    watch.message(1 * NS)
    assert watch.latest_stamp_ns == 2 * NS
    assert not watch.check(2 * NS + 50 * MS, 2 * NS + 40 * MS)


def test_a_timed_out_lockstep_wait_is_a_loss_once_obstacles_were_seen():
    watch = ObstacleWatch(100 * MS)
    watch.message(0)
    assert watch.wait_timed_out(T) and watch.lost_since_ns == T
    assert not watch.wait_timed_out(2 * T) and watch.lost_since_ns == T


# ---- EstimateAge --------------------------------------------------------------------------------

def test_an_estimate_behind_clock_by_more_than_the_timeout_is_stale():
    age = EstimateAge(100 * MS, 50 * MS, 0.004, 0.02)
    f = age.judge(stamp_ns=1 * NS, clock_ns=1 * NS + 100 * MS + 1, wall_ns=0)
    assert f.stale and "100 ms behind /clock" in f.reason
    assert not age.judge(1 * NS, 1 * NS + 100 * MS, wall_ns=5 * NS).stale


def test_a_sudden_wall_lag_above_the_floor_is_stale_and_a_steady_one_is_absorbed():
    age = EstimateAge(100 * MS, 50 * MS, 0.004, 0.02)
    offset = 7 * NS                           # wall - sim: any constant offset
    for k in range(10):
        assert not age.judge(k * T, k * T, k * T + offset).stale
    # 60 ms of extra lag at once: stale
    f = age.judge(10 * T, 10 * T, 10 * T + offset + 60 * MS)
    assert f.stale and "latency floor" in f.reason
    # a sim persistently 60 ms further behind: the floor creeps up by 2 ms per estimate
    verdicts = [age.judge(k * T, k * T, k * T + offset + 60 * MS).stale for k in range(11, 60)]
    assert verdicts[0] and not verdicts[-1]
    first_fresh = verdicts.index(False)
    assert 3 <= first_fresh <= 6, verdicts          # (60 - 50) ms / 2 ms per estimate


def test_the_delay_adds_transport_lag_and_solve_time_capped_at_the_period():
    age = EstimateAge(100 * MS, 50 * MS, 0.004, 0.02)
    f = age.judge(0, 0, 3 * NS)
    assert not f.stale and f.delay == pytest.approx(0.004 + 0.0 + 0.004)
    f = age.judge(T, T, 3 * NS + T + 10 * MS)       # 10 ms above the (crept) floor
    assert f.delay == pytest.approx(0.004 + (10 - 2) * 1e-3 + 0.004)
    for _ in range(100):
        age.record_solve(0.05)
    assert age.judge(2 * T, 2 * T, 3 * NS + 2 * T).delay == pytest.approx(0.02)
    no_comp = EstimateAge(100 * MS, 50 * MS, 0.004, 0.02, latency_compensation=False)
    assert no_comp.judge(0, 0, 3 * NS).delay == 0.0


# ---- FallbackReport -----------------------------------------------------------------------------

def test_report_names_solver_fallbacks_and_safe_stops_with_since():
    r = FallbackReport()
    assert r.update(0, "none", "ok") == "none" and r.since_ns is None
    assert r.update(T, "lqr", "stale estimate") == "lqr"
    assert (r.since_ns, r.reason) == (T, "stale estimate")
    assert r.update(2 * T, "lqr", "stale again") == "lqr" and r.since_ns == T
    # a safe stop under a normal solve: brake_and_hold, since the stop started
    kind = r.update(5 * T, "none", "ok", "obstacle messages lost at 80 ns", 80)
    assert (kind, r.since_ns, r.reason) == ("brake_and_hold", 80, "obstacle messages lost at 80 ns")
    # the solver's own fallback during a stop names itself first
    assert r.update(6 * T, "shifted", "qp failed", "obstacle messages lost", 80) == "shifted"
    assert r.since_ns == 6 * T
    assert r.update(7 * T, "none", "ok") == "none" and r.since_ns is None


# ---- braking: one profile ----------------------------------------------------------------------

def test_braking_reference_decelerates_uniformly_to_its_rest_point():
    v = np.array([0.3, 0.4])                    # 0.5 m/s
    b = BrakingReference([1.0, 2.0], v, t0=3.0, deceleration=0.5, yaw=0.2)
    assert b.stop_duration == pytest.approx(1.0)
    assert np.allclose(b.rest_position, [1.0 + 0.25 * 0.6, 2.0 + 0.25 * 0.8])
    t = np.linspace(2.0, 5.0, 301)
    s = b.sample(t)
    speed = np.hypot(s[:, 5], s[:, 6])
    tau = np.clip(t - 3.0, 0.0, 1.0)
    assert np.allclose(speed, np.where(t < 4.0, 0.5 * (1 - tau), 0.0))
    # from t0 on, positions are the integral of the velocities (no jump); rest at the rest point
    after = t >= 3.0
    dp = np.diff(s[after, 0:2], axis=0)
    mid = 0.5 * (s[after][1:, 5:7] + s[after][:-1, 5:7]) * np.diff(t[after])[:, None]
    assert np.allclose(dp, mid, atol=1e-4)
    assert np.allclose(s[t >= 4.0, 0:2], b.rest_position)
    assert np.all(s[:, 4] == 0.2) and np.all(s[:, [2, 3, 7, 8, 9]] == 0.0)
    assert b.stopping_distance(0.5, 0.5) == pytest.approx(0.25)


def test_braking_to_a_moved_rest_point_keeps_the_profile_and_ends_there():
    b = BrakingReference([0.0, 0.0], [0.0, 0.0], t0=0.0, deceleration=0.5, rest=[0.1, 0.0])
    assert b.stop_duration == pytest.approx(2 * math.sqrt(0.1 / 0.5))
    s = b.sample([0.0, b.stop_duration, 10.0])
    assert np.allclose(s[1:, 0:2], [0.1, 0.0]) and np.allclose(s[1:, 5:7], 0.0)
    still = BrakingReference([1.0, 1.0], [0.0, 0.0], 0.0, 0.5)
    assert np.allclose(still.sample([0.0, 1.0])[:, 0:2], 1.0)
    with pytest.raises(ValueError):
        BrakingReference([0, 0], [1, 0], 0.0, 0.0)


# ---- the safe stop ------------------------------------------------------------------------------

def test_held_obstacles_move_on_for_the_bounded_time_then_stand_still():
    ob = obstacle(pos=(0.0, 0.0), vel=(1.0, 0.0), stamp=1 * NS)
    at = {t: held_obstacles([ob], t, 500 * MS)[0] for t in (1 * NS, 1 * NS + 200 * MS, 3 * NS)}
    assert np.allclose(at[1 * NS].position, [0.0, 0.0]) and np.allclose(at[1 * NS].velocity, [1, 0])
    assert np.allclose(at[1 * NS + 200 * MS].position, [0.2, 0.0])
    assert np.allclose(at[3 * NS].position, [0.5, 0.0]) and np.allclose(at[3 * NS].velocity, 0)
    assert all(o.stamp_ns == t and o.radius == 0.3 and o.id == 0 for t, o in at.items())
    centres, radii = final_positions([ob], 500 * MS)
    assert np.allclose(centres, [[0.5, 0.0]]) and np.allclose(radii, [0.3])
    static = obstacle(pos=(2.0, 1.0), stamp=0)
    assert np.allclose(held_obstacles([static], 9 * NS, 500 * MS)[0].position, [2.0, 1.0])


def test_clear_point_leaves_every_disc_radially():
    c, r = np.array([[0.0, 0.0]]), np.array([0.3])
    assert np.allclose(clear_point([0.5, 0.0], c, r, 0.1), [0.5, 0.0])         # already clear
    assert np.allclose(clear_point([0.2, 0.0], c, r, 0.1), [0.4, 0.0])
    assert np.allclose(clear_point([0.0, 0.0], c, r, 0.1, away_from=[0.0, -1.0]), [0.0, -0.4])
    # two overlapping discs: out of both
    c2 = np.array([[0.0, 0.0], [0.7, 0.0]])
    p = clear_point([0.35, 0.05], c2, np.array([0.3, 0.3]), 0.1)
    assert np.all(np.hypot(*(p - c2).T) >= 0.4 - 1e-9), p


def test_safe_stop_freezes_one_hold_point_and_never_reanchors_it():
    stop = SafeStop(SafeStopConfig(deceleration=0.5, hold_clearance=0.1, obstacle_margin=0.02))
    assert stop.update([], 0, np.zeros(10)) is None and not stop.active
    x = np.zeros(10)
    x[0:2], x[5:7] = [1.0, 0.0], [0.5, 0.0]
    ref = stop.update([StopCause.CMD_VEL_STALE], 3 * NS, x)
    assert stop.active and stop.since_ns == 3 * NS and not stop.fault
    assert np.allclose(ref.rest_position, [1.25, 0.0])
    assert stop.reason() == f"cmd_vel stale at {3 * NS} ns"
    drifted = x.copy()
    drifted[0:2] = [5.0, 5.0]                   # a drifting estimate moves nothing
    again = stop.update([StopCause.CMD_VEL_STALE, StopCause.OBSTACLES_LOST], 4 * NS, drifted,
                        [obstacle(pos=(1.25, 0.0))])
    assert again is ref and stop.fault and stop.since_ns == 3 * NS
    assert stop.reason().startswith("cmd_vel stale, obstacle messages lost")
    assert stop.update([], 5 * NS, drifted) is None and stop.reason() == ""
    # a new stop plans afresh from the estimate of that instant
    assert np.allclose(stop.update([StopCause.PATH_EXPIRED], 6 * NS, drifted).rest_position,
                       [5.25, 5.0])


def test_safe_stop_rests_clear_of_the_known_obstacles():
    stop = SafeStop(SafeStopConfig(deceleration=0.5, hold_clearance=0.1, obstacle_margin=0.02))
    x = np.zeros(10)
    x[5] = 0.5                                  # braking point (0.25, 0): inside the disc
    ob = obstacle(pos=(0.5, 0.2), r=0.3)
    ref = stop.update([StopCause.OBSTACLES_LOST], 0, x, [ob])
    gap = float(np.hypot(*(ref.rest_position - ob.position))) - ob.radius
    assert gap == pytest.approx(0.12)
    s = ref.sample([0.0, ref.stop_duration, ref.stop_duration + 5.0])
    assert np.allclose(s[0, 0:2], 0.0) and np.allclose(s[0, 5:7], [0.5, 0.0], atol=0.25)
    assert np.allclose(s[1:, 0:2], ref.rest_position) and np.allclose(s[1:, 5:7], 0.0)


def _x(px, py, vx=0.0, vy=0.0):
    x = np.zeros(10)
    x[0:2], x[5:7] = (px, py), (vx, vy)
    return x


def test_expired_path_judged_once_at_its_end():
    exp = PathExpiry(tolerance=0.1, deceleration=0.5)
    end = (10 * NS, np.array([3.0, 3.0]))
    assert not exp.check(end, 10 * NS, _x(0.0, 0.0))             # not past its end yet
    assert exp.check(end, 10 * NS + T, _x(2.0, 2.0))             # late and far: expired
    assert exp.check(end, 20 * NS, _x(3.0, 3.0))                 # the verdict stands
    on_time = (30 * NS, np.array([4.0, 4.0]))
    assert not exp.check(on_time, 30 * NS + T, _x(3.95, 4.0))    # arrived: just hold the end
    assert not exp.check(on_time, 40 * NS, _x(0.0, 0.0))         # judged once
    assert not exp.check(None, 50 * NS, _x(0.0, 0.0))


def test_a_path_end_within_the_stopping_distance_is_held_not_expired():
    end = (0, np.array([1.0, 0.0]))
    # 0.5 m/s stops within 0.25 m: 0.4 m away is beyond 0.1 + 0.25, 0.3 m is not
    assert PathExpiry(0.1, 0.5).check(end, T, _x(0.60, 0.0, 0.5))
    assert not PathExpiry(0.1, 0.5).check(end, T, _x(0.70, 0.0, 0.5))
    assert not PathExpiry(0.1, 0.5).check(end, T, _x(0.70, 0.0, 0.0, 0.5))   # any direction


def test_safe_stop_config_errors_name_the_key():
    with pytest.raises(ConfigError, match="stop_deceleration"):
        SafeStopConfig(deceleration=0.0)
    with pytest.raises(ConfigError, match="hold_clearance"):
        SafeStopConfig(hold_clearance=-1.0)


def test_a_stop_for_lost_obstacles_reports_its_pause_when_released():
    stop = SafeStop()
    stop.update([StopCause.OBSTACLES_LOST], 3 * NS, np.zeros(10))
    assert stop.update([StopCause.OBSTACLES_LOST], 4 * NS, np.zeros(10)) is not None
    assert stop.pause_ns == 0
    assert stop.update([], 9 * NS, np.zeros(10)) is None and stop.pause_ns == 6 * NS
    assert stop.update([], 10 * NS, np.zeros(10)) is None and stop.pause_ns == 0
    # a stale command or an expired path ends with a new input: nothing to postpone
    stop.update([StopCause.CMD_VEL_STALE], 11 * NS, np.zeros(10))
    stop.update([], 12 * NS, np.zeros(10))
    assert stop.pause_ns == 0


def test_a_path_paused_by_an_obstacle_loss_is_judged_by_its_postponed_end():
    stop = SafeStop(SafeStopConfig(deceleration=0.5, hold_clearance=0.1, obstacle_margin=0.02))
    end = (12 * NS, np.array([2.0, 0.0]))
    assert stop.paused_end(end, 5 * NS) == end                   # no stop: the path's own end
    stop.update([StopCause.OBSTACLES_LOST], 3 * NS, _x(1.0, 0.0))
    # the obstacles return at 16.7 s, beyond the path's 12 s: the loss (13.7 s so far) moves
    # the end to 25.7 s, so the path is not past its end and does not expire
    back = int(16.7 * NS)
    postponed = stop.paused_end(end, back)
    assert postponed[0] == 12 * NS + back - 3 * NS
    assert not PathExpiry(0.1, 0.5).check(postponed, back, _x(1.0, 0.0))
    assert PathExpiry(0.1, 0.5).check(end, back, _x(1.0, 0.0))  # judged by the old end: expired
    assert stop.paused_end(None, back) is None
    # a stop for another cause (a stale cmd_vel) does not pause the path
    stale = SafeStop(SafeStopConfig(deceleration=0.5, hold_clearance=0.1, obstacle_margin=0.02))
    stale.update([StopCause.CMD_VEL_STALE], 3 * NS, _x(1.0, 0.0))
    assert stale.paused_end(end, back) == end


def test_a_seen_publisher_stands_for_the_refresh_time_and_none_is_asked_again_every_time():
    graph = {"count": 0}
    presence = PublisherPresence(refresh_ns=100)

    def count():
        return graph["count"]
    assert not presence.present(0, count) and not presence.present(1, count)
    assert presence.queries == 2                       # none seen: asked on every call
    graph["count"] = 1
    assert presence.present(2, count) and presence.queries == 3
    graph["count"] = 0                                 # the publisher leaves
    assert presence.present(50, count) and presence.present(101, count)
    assert presence.queries == 3                       # believed until 2 + 100
    assert not presence.present(102, count) and presence.queries == 4
    assert not presence.present(103, count) and presence.queries == 5
